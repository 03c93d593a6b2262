"""``ups learn train`` / ``evaluate`` on a user's own records, and their one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from learn.synthetic import records
from ups.cli.main import app

TINY = [
    "--iterations", "40", "--validate-every", "20", "--obs-encoder", "16", "--action-encoder",
    "8", "--predictor", "16", "--no-progress",
]  # fmt: skip


def _save(folder: Path, seed: int, n: int = 6) -> Path:
    for record in records(n, 20, seed=seed):
        record.save(folder / f"{record.execution_id.replace('/', '-')}.npz")
    return folder


def test_train_then_evaluate_on_held_out_records(tmp_path: Path) -> None:
    runner = CliRunner()
    trained = runner.invoke(
        app,
        ["learn", "train", "--interventions", str(_save(tmp_path / "train", 0)),
         "--out", str(tmp_path / "model"), *TINY],
    )  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert (tmp_path / "model" / "residual" / "model.safetensors").is_file()
    manifest = json.loads((tmp_path / "model" / "gate" / "manifest.json").read_text())
    assert manifest["learn_config"]["network"]["obs_encoder"] == [16]
    evaluated = runner.invoke(
        app,
        ["learn", "evaluate", "--model", str(tmp_path / "model"), "--interventions",
         str(_save(tmp_path / "test", 1, n=3)), "--json", str(tmp_path / "m.json")],
    )  # fmt: skip
    assert evaluated.exit_code == 0, evaluated.output
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["records"] == 3 and metrics["trained_on"] != metrics["evaluated_on"]
    assert 0.0 <= metrics["gate"]["recall"] <= 1.0 and np.isfinite(metrics["residual"]["mse"])


def test_bad_inputs_are_one_line_errors_before_any_training(tmp_path: Path) -> None:
    runner = CliRunner()
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["learn", "train", "--interventions", str(empty)])
    assert result.exit_code == 2
    assert result.output.strip() == (
        f"error: --interventions {empty}: must be a folder of intervention records (*.npz)"
    )
    result = runner.invoke(
        app, ["learn", "train", "--interventions", str(empty), "--patience", "0"]
    )
    assert result.exit_code == 2 and "--patience 0: must be at least 1" in result.output
    one = _save(tmp_path / "one", 0, n=1)
    result = runner.invoke(
        app, ["learn", "train", "--interventions", str(one), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2 and "at least 2 records with interventions" in result.output
    assert not (tmp_path / "o").exists()
    result = runner.invoke(
        app, ["learn", "evaluate", "--model", str(tmp_path / "o"), "--interventions", str(one)]
    )
    assert result.exit_code == 2 and "train it with `ups learn train`" in result.output
