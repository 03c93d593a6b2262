"""Append-only JSON-lines files: how long jobs write results as they go and resume.

Each finished unit of work (a scored episode, an evaluation rollout, a trace) is appended as one
line and flushed immediately. A job killed mid-write leaves at most one truncated last line,
which :func:`read_records` drops with a warning, so restarting the job redoes only the unit that
was interrupted.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def append_record(path: Path, record: Mapping[str, Any]) -> None:
    """Append one record and make it durable before returning."""
    path.parent.mkdir(parents=True, exist_ok=True)
    line = json.dumps(record, sort_keys=True) + "\n"
    with path.open("a", encoding="utf-8") as handle:
        handle.write(line)
        handle.flush()
        os.fsync(handle.fileno())


def read_records(path: Path) -> Iterator[dict[str, Any]]:
    """Records of a JSON-lines file; a torn final line (an interrupted write) is skipped.

    A malformed line anywhere else is corruption rather than interruption and raises, naming
    the file and line, instead of quietly losing data.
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
                log.warning("%s: dropping a truncated last line (interrupted write)", path)
                _truncate_last_line(path, line)
                return
            raise ValueError(
                f"{path}:{number} is not valid JSON ({error}); the file is corrupt - restore it "
                "or delete it to recompute its records"
            ) from error
        if not isinstance(record, dict):
            raise ValueError(f"{path}:{number} holds a {type(record).__name__}, not a record")
        yield record


def _truncate_last_line(path: Path, line: str) -> None:
    """Remove a torn last line so the next append starts on a fresh line."""
    data = path.read_bytes()
    torn = line.encode("utf-8")
    cut = data.rstrip(b"\n")
    if cut.endswith(torn):
        path.write_bytes(cut[: len(cut) - len(torn)])
