"""``ups bench narration`` and ``ups demo`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from ups.cli.main import app

runner = CliRunner()


def test_narration_for_all_tasks_writes_tables_json_and_figures(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["bench", "narration", "--task", "all", "--run-dir", str(tmp_path), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    for task in ("nut_square", "pnp_cup", "insert_block"):
        saved = json.loads((tmp_path / task / "results.json").read_text())
        assert saved["config"]["task"] == task
        assert (tmp_path / task / "uq_bars.png").stat().st_size > 0
        assert (tmp_path / task / "calibration_scores.png").stat().st_size > 0
        assert task in result.output
    assert result.output.count("q-hat:") == 3


def test_bad_arguments_get_clear_errors(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["bench", "narration", "--task", "stacking", "--run-dir", str(tmp_path)]
    )
    assert result.exit_code != 0 and "unknown task" in result.output
    result = runner.invoke(
        app, ["bench", "narration", "--verifier", "oracle", "--run-dir", str(tmp_path)]
    )
    assert result.exit_code != 0 and "unknown verifier" in result.output


def test_demo_runs_every_task_and_says_what_the_verifier_is(tmp_path: Path) -> None:
    result = runner.invoke(app, ["demo", "--run-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "NOISE MODEL" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["insert_block", "nut_square", "pnp_cup"]
