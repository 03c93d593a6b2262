"""The ``ups verify`` and ``ups cache`` commands, end to end on the local model."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from typer.testing import CliRunner

from ups.cli.main import app

runner = CliRunner()
LEFT = "The robot places the cup in the left bin."
RIGHT = "The robot places the cup in the right bin."


def verify(cache: Path, *extra: str) -> list[str]:
    return [
        "verify",
        "--instruction",
        "put the cup in the left bin",
        "--option",
        LEFT,
        "--option",
        RIGHT,
        "--score",
        "logits",
        "--cache",
        str(cache),
        *extra,
    ]


def test_verify_prints_probabilities_set_and_decision(tmp_path: Path) -> None:
    cache = tmp_path / "responses.sqlite3"
    result = runner.invoke(app, [*verify(cache, "--qhat", "0.65"), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    probs = payload["probs"]
    assert len(probs) == 3 and abs(sum(probs) - 1) < 1e-9
    expected = sorted(y for y, p in enumerate(probs) if 1 - p <= 0.65)
    assert payload["prediction_set"] == expected
    kind = payload["decision"]["kind"]
    if not expected:
        assert kind == "intervene" and payload["decision"]["empty"]
    elif expected == [2]:
        assert kind == "intervene"
    elif len(expected) == 1:
        assert kind == "execute" and payload["decision"]["option"] == expected[0]
    else:
        assert kind == "clarify"
    assert payload["calls"] == 1

    table = runner.invoke(app, [*verify(cache, "--qhat", "1.0"), "--cache-mode", "ro"])
    assert table.exit_code == 0, table.output
    assert "prediction set (qhat=1.0): {A, B, C}" in table.output
    assert "decision: clarify" in table.output
    assert f"{probs[0]:.3f}" in table.output


def test_verify_rejects_bad_arguments_on_one_line(
    tmp_path: Path, one_line_error: Callable[[list[str], str], None]
) -> None:
    cache = tmp_path / "c.sqlite3"
    one_line_error([*verify(cache), "--score", "magic"], "error: --score magic: must be one of")
    one_line_error(
        [*verify(cache), "--llm", "nonsense:thing"], "error: --llm nonsense:thing: expected one of"
    )
    one_line_error([*verify(cache), "--qhat", "1.5"], "error: --qhat 1.5: must be between 0")
    one_line_error(
        [*verify(cache), "--option", LEFT], "error: --option ['The robot places the cup in the"
    )
    absent = tmp_path / "absent.sqlite3"
    one_line_error(
        [*verify(absent), "--cache-mode", "ro"], f"error: --cache {absent}: a read-only cache"
    )
    corrupt = tmp_path / "corrupt.sqlite3"
    corrupt.write_bytes(b"not a database" * 100)
    one_line_error(verify(corrupt), f"error: --cache {corrupt}: not a usable response cache")
    assert not cache.exists()  # nothing was asked of the model


def test_cache_commands_reject_bad_paths_on_one_line(
    tmp_path: Path, one_line_error: Callable[[list[str], str], None]
) -> None:
    absent = tmp_path / "none.sqlite3"
    one_line_error(["cache", "stats", "--path", str(absent)], f"error: --path {absent}: no")
    corrupt = tmp_path / "corrupt.sqlite3"
    corrupt.write_bytes(b"not a database" * 100)
    one_line_error(
        ["cache", "export", str(tmp_path / "out.jsonl"), "--path", str(corrupt)],
        f"error: --path {corrupt}: not a usable response cache",
    )
    one_line_error(
        ["cache", "import", str(tmp_path / "missing.jsonl"), "--path", str(tmp_path / "c")],
        "error: SOURCE",
    )
    assert corrupt.read_bytes() == b"not a database" * 100


def test_cache_stats_export_import(tmp_path: Path) -> None:
    cache = tmp_path / "a.sqlite3"
    assert runner.invoke(app, verify(cache, "--llm", "local:smollm2")).exit_code == 0
    stats = runner.invoke(app, ["cache", "stats", "--path", str(cache)])
    assert stats.exit_code == 0, stats.output
    assert "1 entries" in stats.output and "local:smollm2" in stats.output
    dump = tmp_path / "dump.jsonl"
    exported = runner.invoke(app, ["cache", "export", str(dump), "--path", str(cache)])
    assert exported.exit_code == 0 and "exported 1 entries" in exported.output
    (line,) = dump.read_text().splitlines()
    assert json.loads(line)["op"] == "choice"
    other = tmp_path / "b.sqlite3"
    imported = runner.invoke(app, ["cache", "import", str(dump), "--path", str(other)])
    assert imported.exit_code == 0 and "imported 1 entries" in imported.output
    again = runner.invoke(app, ["cache", "import", str(dump), "--path", str(other)])
    assert "imported 0 entries; 1 were already present" in again.output
    replay = runner.invoke(
        app, [*verify(other, "--llm", "local:smollm2"), "--cache-mode", "ro", "--json"]
    )
    assert replay.exit_code == 0, replay.output
    assert json.loads(replay.stdout)["details"]["cache_hits"] == 1
