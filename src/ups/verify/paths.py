"""Where the verifier keeps per-user files: converted model weights and the response cache."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

CACHE_DIR_ENV = "UPS_CACHE_DIR"


def user_cache_dir() -> Path:
    """``$UPS_CACHE_DIR``, else ``$XDG_CACHE_HOME/ups``, else ``~/.cache/ups``.

    The directory is not created here: callers create the sub-directory they write to, so that
    merely resolving the path (e.g. for ``ups cache stats``) leaves no trace on disk.
    """
    explicit = os.environ.get(CACHE_DIR_ENV)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "ups"


def default_response_cache_path() -> Path:
    """The response cache used when no path is given."""
    return user_cache_dir() / "responses.sqlite3"


ADAPTED_VERIFIER = "ups-verifier"
"""The local model name of the adapted verifier: the base model with the shipped adapter."""
ADAPTER_FILE = "adapter.safetensors"
"""The adapter file, in a training run and in the shipped asset folder."""


def shipped_adapter_dir() -> Path:
    """Where the adapter of ``local:ups-verifier`` and its manifest ship in the package."""
    with resources.as_file(resources.files("ups.verify").joinpath("assets", ADAPTED_VERIFIER)) as p:
        return Path(p)


def default_verifier() -> str:
    """The offline default backend: the adapted verifier when its adapter ships, else the
    un-adapted base model."""
    adapter = shipped_adapter_dir() / ADAPTER_FILE
    return f"local:{ADAPTED_VERIFIER}" if adapter.is_file() else "local:smollm2"
