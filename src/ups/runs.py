"""Run directories: one folder per experiment, with a manifest that says what made it.

Every artifact (dataset, checkpoint, scored episodes, figures) is written under a run directory
whose ``manifest.json`` records the configuration, seeds, package versions and git revision. A
figure can then be traced back to the exact inputs, and a long job that is restarted in the same
directory can check that it is resuming the same experiment rather than mixing two.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import subprocess
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"

TRACKED_PACKAGES = (
    "ups",
    "numpy",
    "torch",
    "diffusers",
    "robosuite",
    "mujoco",
    "transformers",
    "openai",
    "google-genai",
)


class RunDirMismatchError(RuntimeError):
    """A run directory already holds an experiment with a different configuration."""


def package_versions(names: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str]:
    """Installed versions of the packages that decide a result (absent ones are skipped)."""
    versions = {"python": platform.python_version()}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return versions


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes: how manifests name the weights and adapters they used."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def git_revision(path: Path | None = None) -> str | None:
    """The commit of the source tree (with ``+dirty`` when it has local changes), if known."""
    where = path or Path(__file__).resolve().parent
    try:
        revision = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return revision + ("+dirty" if dirty else "")


def _jsonable(value: Any) -> Any:
    """Round-trip through JSON so that configs compare equal to what was stored."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


@dataclass(frozen=True)
class RunDir:
    """A directory of artifacts with its manifest."""

    path: Path

    @classmethod
    def open(
        cls,
        path: Path | str,
        *,
        kind: str,
        config: Mapping[str, Any],
        seeds: Mapping[str, int] | None = None,
    ) -> RunDir:
        """Create the run directory, or reopen it to resume the same experiment.

        Reopening with a different ``kind`` or ``config`` raises :class:`RunDirMismatchError`:
        appending results of another configuration would silently corrupt the experiment.
        """
        root = Path(path)
        root.mkdir(parents=True, exist_ok=True)
        manifest_path = root / MANIFEST
        stored_config = _jsonable(dict(config))
        stored_seeds = _jsonable(dict(seeds or {}))
        if manifest_path.exists():
            manifest = json.loads(manifest_path.read_text())
            if manifest.get("kind") != kind or manifest.get("config") != stored_config:
                raise RunDirMismatchError(
                    f"{root} already holds a '{manifest.get('kind')}' run with another "
                    f"configuration ({manifest.get('config')}); pass a new run directory to "
                    "start a different experiment, or delete this one to start over"
                )
            if manifest.get("seeds") != stored_seeds:
                raise RunDirMismatchError(
                    f"{root} was started with seeds {manifest.get('seeds')}, not {stored_seeds}"
                )
            manifest.setdefault("resumed", []).append(_now())
        else:
            manifest = {
                "kind": kind,
                "config": stored_config,
                "seeds": stored_seeds,
                "created": _now(),
                "command": sys.argv,
                "versions": package_versions(),
                "git_revision": git_revision(),
            }
        manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        return cls(root)

    @property
    def manifest(self) -> dict[str, Any]:
        loaded: dict[str, Any] = json.loads((self.path / MANIFEST).read_text())
        return loaded

    def file(self, name: str) -> Path:
        """Path of an artifact inside the run directory (parent folders are created)."""
        target = self.path / name
        target.parent.mkdir(parents=True, exist_ok=True)
        return target

    def record_output(self, name: str, description: str) -> None:
        """List an artifact in the manifest so readers know what each file is."""
        manifest = self.manifest
        manifest.setdefault("outputs", {})[name] = description
        (self.path / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


@dataclass(frozen=True)
class Step:
    """One stage of a multi-stage job (``ups reproduce``), resumable on its own.

    ``run`` runs the stage, or resumes it from its own records, and returns a JSON-able summary;
    the job records that summary when the stage finishes and skips the stage on a rerun.
    """

    name: str
    description: str
    run: Callable[[], dict[str, Any]]


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")
