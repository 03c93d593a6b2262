"""Append-only JSON-lines files: how long jobs write results as they go and resume.

Each finished unit of work (a scored episode, an evaluation rollout, a trace) is appended as one
line and flushed immediately. A job killed mid-write leaves at most one torn last line.
:func:`read_records` skips it with a warning and never changes the file: reading is always safe.
The next :func:`append_record`, which is what resuming a job does, moves the torn line to a
``.torn`` file beside it (so nothing is lost) before appending, and says so on the console.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

TORN_SUFFIX = ".torn"


def torn_path(path: Path) -> Path:
    """Where :func:`append_record` keeps the torn last line of ``path``."""
    return path.with_name(path.name + TORN_SUFFIX)


def append_record(path: Path, record: Mapping[str, Any]) -> None:
    """Append one record and make it durable before returning."""
    path.parent.mkdir(parents=True, exist_ok=True)
    _set_torn_line_aside(path)
    line = json.dumps(record, sort_keys=True) + "\n"
    with path.open("a", encoding="utf-8") as handle:
        handle.write(line)
        handle.flush()
        os.fsync(handle.fileno())


def read_records(path: Path) -> Iterator[dict[str, Any]]:
    """Records of a JSON-lines file; a torn final line (an interrupted write) is skipped.

    A malformed line anywhere else is corruption rather than interruption and raises, naming
    the file and line, instead of quietly losing data. The file is never modified.
    """
    if not path.exists():
        return
    lines = path.read_text(encoding="utf-8").splitlines()
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            if number == len(lines):
                log.warning(
                    "%s: skipping a torn last line (an interrupted write); the next append "
                    "moves it to %s",
                    path,
                    torn_path(path).name,
                )
                return
            raise ValueError(
                f"{path}:{number} is not valid JSON ({error}); the file is corrupt - restore it "
                "or delete it to recompute its records"
            ) from error
        if not isinstance(record, dict):
            raise ValueError(f"{path}:{number} holds a {type(record).__name__}, not a record")
        yield record


def _set_torn_line_aside(path: Path) -> None:
    """Move a last line that does not end in a newline (a torn write) to the ``.torn`` file.

    Every complete record ends with a newline, so a file that does not is exactly one whose
    last write was interrupted. A last line that is a whole record but lost only its newline
    is kept, and completed.
    """
    if not path.exists():
        return
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return
    cut = data.rfind(b"\n") + 1
    if _is_record(data[cut:]):
        with path.open("ab") as handle:
            handle.write(b"\n")
        return
    with torn_path(path).open("ab") as torn:
        torn.write(data[cut:] + b"\n")
        torn.flush()
        os.fsync(torn.fileno())
    with path.open("r+b") as handle:
        handle.truncate(cut)
    log.warning(
        "%s: its torn last line was moved to %s before resuming", path, torn_path(path).name
    )


def _is_record(line: bytes) -> bool:
    try:
        return isinstance(json.loads(line), dict)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return False
