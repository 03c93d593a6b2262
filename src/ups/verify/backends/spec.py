"""Backend specs: one string names a backend and its model, e.g. on the command line.

- ``local:smollm2`` (or ``local:/path/to/model.gguf``): the embedded offline model, in float32;
  ``local:smollm2@bfloat16`` runs its projections in bfloat16 (faster only on CPUs with native
  bfloat16 arithmetic, e.g. AMX; the others emulate it, 2.5-7x slower per query);
- ``openai:<base_url>#<model>``, e.g. ``openai:http://127.0.0.1:8000/v1#smollm2``;
- ``gemini:<model>``, e.g. ``gemini:gemini-2.0-flash``.

The spec is also the backend's :attr:`~ups.verify.backends.base.Backend.name`, which keys the
response cache: the same model behind two servers is cached separately.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ups.verify.backends.base import Backend

KINDS = ("local", "openai", "gemini")
EXAMPLES = "local:smollm2, openai:http://127.0.0.1:8000/v1#smollm2, gemini:gemini-2.0-flash"
LOCAL_DTYPES = ("float32", "bfloat16")
"""The weight types of a local model, named after ``@`` (the first is the default)."""


@dataclass(frozen=True)
class BackendSpec:
    kind: str
    model: str
    base_url: str | None = None
    dtype: str = LOCAL_DTYPES[0]

    def __str__(self) -> str:
        if self.kind == "openai":
            return f"openai:{self.base_url}#{self.model}"
        suffix = "" if self.dtype == LOCAL_DTYPES[0] else f"@{self.dtype}"
        return f"{self.kind}:{self.model}{suffix}"


def parse_spec(spec: str) -> BackendSpec:
    kind, sep, rest = spec.strip().partition(":")
    if not sep or kind not in KINDS or not rest:
        raise ValueError(f"bad backend spec {spec!r}: expected one of {EXAMPLES}")
    if kind == "openai":
        base_url, sep, model = rest.rpartition("#")
        if not sep or not base_url or not model:
            raise ValueError(
                f"bad backend spec {spec!r}: an OpenAI-compatible backend is written "
                "openai:<base_url>#<model>, e.g. openai:http://127.0.0.1:8000/v1#smollm2"
            )
        return BackendSpec("openai", model, base_url.rstrip("/"))
    if kind == "local":
        model, sep, dtype = rest.rpartition("@")
        if sep and "/" not in dtype and "." not in dtype:  # not part of a path
            if dtype not in LOCAL_DTYPES or not model:
                raise ValueError(
                    f"bad backend spec {spec!r}: a local model is written local:<model> or "
                    f"local:<model>@<dtype> with dtype one of {', '.join(LOCAL_DTYPES)}"
                )
            return BackendSpec(kind, model, dtype=dtype)
    return BackendSpec(kind, rest)


def open_backend(spec: str, *, threads: int = 1, cache_dir: Path | None = None) -> Backend:
    """Open the backend a spec names (no response cache: see :func:`ups.verify.cache.cached`).

    ``threads`` and ``cache_dir`` (where converted weights live) apply to local models only.
    """
    parsed = parse_spec(spec)
    if parsed.kind == "local":
        from ups.verify.backends.local import LocalBackend

        return LocalBackend.open(
            parsed.model, threads=threads, cache_dir=cache_dir, dtype=parsed.dtype
        )
    if parsed.kind == "openai":
        from ups.verify.backends.openai_compat import OpenAIBackend

        assert parsed.base_url is not None
        return OpenAIBackend(parsed.base_url, parsed.model)
    from ups.verify.backends.gemini import GeminiBackend

    return GeminiBackend(parsed.model)
