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


def test_audit_on_synthetic_and_on_scored_episodes(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "bench",
            "audit",
            "--n",
            "30",
            "--epsilon",
            "0.1,0.2",
            "--rule",
            "ups,knowno",
            "--splits",
            "300",
            "--out",
            str(tmp_path / "synthetic"),
        ],
    )
    assert result.exit_code == 0, result.output
    cells = json.loads((tmp_path / "synthetic" / "audit.json").read_text())
    assert len(cells) == 4 and all(c["within_bounds"] for c in cells)
    assert (tmp_path / "synthetic" / "audit.png").stat().st_size > 0

    runner.invoke(app, ["bench", "narration", "--run-dir", str(tmp_path / "run"), "--no-progress"])
    scored = [str(tmp_path / "run" / "scored" / f"{s}.jsonl") for s in ("calibration", "test")]
    result = runner.invoke(
        app,
        [
            "bench",
            "audit",
            "--n",
            "60",
            "--epsilon",
            "0.15",
            "--rule",
            "ups",
            "--splits",
            "200",
            "--scored",
            scored[0],
            "--scored",
            scored[1],
            "--out",
            str(tmp_path / "scored"),
        ],
    )
    assert result.exit_code == 0, result.output
    (cell,) = json.loads((tmp_path / "scored" / "audit.json").read_text())
    assert cell["n_calibration"] == 60 and cell["n_test"] == 60
