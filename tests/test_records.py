"""Append-only records survive interruption and refuse corruption."""

from __future__ import annotations

from pathlib import Path

import pytest

from ups.records import append_record, read_records, torn_path


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "out" / "results.jsonl"
    append_record(path, {"id": 1, "value": [0.5, 0.5]})
    append_record(path, {"id": 2})
    assert list(read_records(path)) == [{"id": 1, "value": [0.5, 0.5]}, {"id": 2}]


def test_torn_last_line_is_skipped_and_appending_continues(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    append_record(path, {"id": 1})
    with path.open("a") as handle:
        handle.write('{"id": 2, "val')  # the process died mid-write
    assert list(read_records(path)) == [{"id": 1}]
    append_record(path, {"id": 2})
    assert list(read_records(path)) == [{"id": 1}, {"id": 2}]


def test_reading_never_changes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    append_record(path, {"id": 1})
    with path.open("a") as handle:
        handle.write('{"id": 2, "val')
    before = path.read_bytes()
    assert list(read_records(path)) == [{"id": 1}]
    assert list(read_records(path)) == [{"id": 1}]
    assert path.read_bytes() == before
    assert not torn_path(path).exists()


def test_resuming_sets_the_torn_line_aside(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "results.jsonl"
    append_record(path, {"id": 1})
    with path.open("a") as handle:
        handle.write('{"id": 2, "val')
    append_record(path, {"id": 3})
    assert path.read_text() == '{"id": 1}\n{"id": 3}\n'
    assert torn_path(path).read_text() == '{"id": 2, "val\n'
    assert "moved to results.jsonl.torn" in caplog.text


def test_a_whole_record_missing_only_its_newline_is_kept(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    path.write_text('{"id": 1}\n{"id": 2}')
    append_record(path, {"id": 3})
    assert list(read_records(path)) == [{"id": 1}, {"id": 2}, {"id": 3}]
    assert not torn_path(path).exists()


def test_corruption_in_the_middle_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    path.write_text('{"id": 1}\nnot json\n{"id": 3}\n')
    with pytest.raises(ValueError, match=r"results.jsonl:2"):
        list(read_records(path))


def test_missing_file_has_no_records(tmp_path: Path) -> None:
    assert list(read_records(tmp_path / "absent.jsonl")) == []
