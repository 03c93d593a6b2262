"""The nut-square commands end to end, on a tiny configuration (2 demos, a few steps)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ups.cli.main import app
from ups.policies.dataset import load_trajectories
from ups.records import read_records
from ups.tasks.nut_square.layout import OBS_LAYOUT

TINY_POLICY = {
    "policy": {"denoiser": {"kind": "mlp", "mlp_hidden": [64, 64]}, "inference_steps": 4},
    "train": {"batch_size": 16, "warmup_steps": 2, "checkpoint_every": 5, "log_every": 5},
}
TINY_WORLD_MODEL = {
    "world_model": {"members": 2, "hidden_dim": 16, "layers": 1},
    "train": {"batch_size": 2, "warmup_steps": 1, "checkpoint_every": 2, "log_every": 1},
    "rollout_steps": 4,
}

runner = CliRunner()


def _run(*args: str) -> str:
    result = runner.invoke(app, ["task", "nut-square", *args])
    assert result.exit_code == 0, result.output + repr(result.exception)
    return result.output


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("nut-square")
    (root / "policy.json").write_text(json.dumps(TINY_POLICY))
    (root / "world_model.json").write_text(json.dumps(TINY_WORLD_MODEL))
    _run("demos", "--root", str(root), "--n-demos", "2")
    return root


def test_demos_hold_one_trajectory_per_mode(root: Path) -> None:
    trajectories = load_trajectories(root / "demos.hdf5", OBS_LAYOUT)
    assert len(trajectories) == 2


def test_train_policy_is_reproducible_and_resumes(root: Path) -> None:
    config = str(root / "policy.json")
    out = _run("train-policy", "--root", str(root), "--steps", "10", "--config", config)
    assert "10 steps" in out
    weights = root / "policy" / "model.safetensors"
    first = _sha(weights)
    again = _run("train-policy", "--root", str(root), "--steps", "10", "--config", config)
    assert "resumed from step 10" in again and _sha(weights) == first
    other = root / "policy-copy"
    _run(
        "train-policy",
        "--root",
        str(root),
        "--steps",
        "10",
        "--config",
        config,
        "--out",
        str(other),
    )
    assert _sha(other / "model.safetensors") == first
    manifest = json.loads((root / "policy" / "manifest.json").read_text())
    assert manifest["config"]["train"]["steps"] == 10 and manifest["seeds"] == {"train": 0}
    changed = runner.invoke(
        app,
        [
            "task",
            "nut-square",
            "train-policy",
            "--root",
            str(root),
            "--steps",
            "11",
            "--config",
            config,
        ],
    )
    assert changed.exit_code != 0 and "another configuration" in str(changed.exception)


def test_rollouts_world_model_and_evaluation(root: Path) -> None:
    _run(
        "train-policy", "--root", str(root), "--steps", "10", "--config", str(root / "policy.json")
    )
    out = _run("rollouts", "--root", str(root), "--n", "1")
    rollouts = load_trajectories(root / "rollouts" / "rollouts.hdf5", OBS_LAYOUT)
    assert len(rollouts) == 1 and rollouts[0].attrs["seed"] == 100_000
    assert "episodes: 1" in out
    # rerunning with the same arguments finds the rollout done and stores nothing twice
    _run("rollouts", "--root", str(root), "--n", "1")
    assert len(load_trajectories(root / "rollouts" / "rollouts.hdf5", OBS_LAYOUT)) == 1
    # a larger --n extends the same run with the next seed
    _run("rollouts", "--root", str(root), "--n", "2")
    extended = load_trajectories(root / "rollouts" / "rollouts.hdf5", OBS_LAYOUT)
    assert [t.attrs["seed"] for t in extended] == [100_000, 100_001]

    out = _run(
        "train-world-model",
        "--root",
        str(root),
        "--steps",
        "2",
        "--config",
        str(root / "world_model.json"),
    )
    assert "4 trajectories" in out and (root / "world_model" / "model.safetensors").exists()

    out = _run("evaluate", "--root", str(root), "--episodes", "1")
    records = list(read_records(root / "eval" / "episodes.jsonl"))
    assert [r["seed"] for r in records] == [10_000]
    success = 0.0 if records[0]["outcome"] == "failure" else 1.0
    assert f"success: {success:.1%}" in out


def test_noised_rollouts_leave_the_clean_path_in_a_run_of_their_own(root: Path) -> None:
    _run("rollouts", "--root", str(root), "--n", "1", "--action-noise", "0.1")
    (noised,) = load_trajectories(root / "rollouts-noise0.1" / "rollouts.hdf5", OBS_LAYOUT)
    (clean,) = load_trajectories(root / "rollouts" / "rollouts.hdf5", OBS_LAYOUT)[:1]
    assert noised.attrs["seed"] == clean.attrs["seed"] == 100_000
    assert noised.attrs["source"] == "base policy rollout, action noise 0.1"
    # the same reset, then other actions: the recorded ones are the perturbed ones
    np.testing.assert_array_equal(noised.observations[0], clean.observations[0])
    assert not np.allclose(noised.actions[:8], clean.actions[:8])
    manifest = json.loads((root / "rollouts-noise0.1" / "manifest.json").read_text())
    assert manifest["config"]["action_noise"] == 0.1
    clean_manifest = json.loads((root / "rollouts" / "manifest.json").read_text())
    assert "action_noise" not in clean_manifest["config"]


def test_untrained_corrections_run_the_base_policy_in_runs_of_their_own(root: Path) -> None:
    """An untrained residual corrects nothing and its gate never fires (both output layers
    start at zero), so the corrected policy's episodes and rollouts are the base policy's on
    the same seeds, in folders named after the correction."""
    from learn.synthetic import TINY
    from ups.learn.models import GatingClassifier, ResidualPolicy
    from ups.learn.training import GATE_DIR, RESIDUAL_DIR
    from ups.policies.normalizer import MinMaxNormalizer
    from ups.tasks.nut_square.layout import OBS_DIM

    rng = np.random.default_rng(0)
    obs_norm = MinMaxNormalizer.fit(rng.uniform(-1, 1, (8, OBS_DIM)))
    action_norm = MinMaxNormalizer.fit(rng.uniform(-1, 1, (8, 7)))
    deltas = MinMaxNormalizer.fit_about_zero(rng.uniform(-1, 1, (8, 7)))
    corrections = root / "corrections"
    ResidualPolicy.build(TINY.network, obs_norm, action_norm, seed=0, delta_normalizer=deltas).save(
        corrections / RESIDUAL_DIR, {}
    )
    GatingClassifier.build(TINY.network, obs_norm, action_norm, seed=1, threshold=0.5).save(
        corrections / GATE_DIR, {}
    )
    out = _run("evaluate", "--root", str(root), "--episodes", "1", "--residual", str(corrections))
    runs = list(root.glob("eval-residual-*"))
    assert len(runs) == 1 and f"+ residual {corrections}" in out
    base = list(read_records(root / "eval" / "episodes.jsonl"))
    assert list(read_records(runs[0] / "episodes.jsonl")) == base

    plain_run = root / "shifted-rollouts"
    _run(
        "rollouts",
        "--root",
        str(root),
        "--n",
        "1",
        "--condition",
        "shifted",
        "--out",
        str(plain_run),
    )
    _run(
        "rollouts", "--root", str(root), "--n", "1", "--condition", "shifted",
        "--residual", str(corrections),
    )  # fmt: skip
    corrected_runs = list(root.glob("rollouts-residual-*"))
    assert len(corrected_runs) == 1 and corrected_runs[0].name == f"rollouts{runs[0].name[4:]}"
    (plain,) = load_trajectories(plain_run / "rollouts.hdf5", OBS_LAYOUT)
    nominal = load_trajectories(root / "rollouts" / "rollouts.hdf5", OBS_LAYOUT)[0]
    assert nominal.attrs["seed"] == plain.attrs["seed"]
    assert not np.allclose(nominal.observations[0], plain.observations[0])  # the nut moved
    (corrected,) = load_trajectories(corrected_runs[0] / "rollouts.hdf5", OBS_LAYOUT)
    assert corrected.attrs["source"] == "corrected policy rollout"
    np.testing.assert_array_equal(corrected.actions, plain.actions)
    np.testing.assert_array_equal(corrected.observations, plain.observations)
    manifest = json.loads((corrected_runs[0] / "manifest.json").read_text())
    assert manifest["config"]["condition"] == "shifted"
    assert manifest["config"]["residual"]["path"] == str(corrections)

    measured = {}
    for name, extra in (("plain", []), ("corrected", ["--residual", str(corrections)])):
        _run(
            "fidelity", "--root", str(root), "--held-out", str(plain_run / "rollouts.hdf5"),
            "--starts", "1", "--k", "2", "--out", str(root / f"{name}.json"), *extra,
        )  # fmt: skip
        measured[name] = json.loads((root / f"{name}.json").read_text())
    assert measured["corrected"]["proposals"] == measured["plain"]["proposals"]
    assert measured["corrected"]["command"] == (
        measured["plain"]["command"] + f" --residual {corrections}"
    )


def test_fidelity_writes_its_measurement(root: Path) -> None:
    out = _run(
        "fidelity",
        "--root",
        str(root),
        "--held-out",
        str(root / "rollouts" / "rollouts.hdf5"),
        "--starts",
        "1",
        "--k",
        "2",
        "--out",
        str(root / "fidelity.json"),
    )
    assert "interleaved proposals (K=2)" in out
    measured = json.loads((root / "fidelity.json").read_text())
    assert measured["command"].startswith("ups task nut-square fidelity")
    grasp = next(p for p in measured["proposals"] if p["phase"] == "grasp")
    assert grasp["compared"] == 2 and sum(grasp["confusion"].values()) == 2
    assert set(grasp["errors"]) == {"nut_position_m", "nut_yaw_deg"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["evaluate", "--episodes", "0"], "error: --episodes 0: must be at least 1"),
        (["rollouts", "--n", "-3"], "error: --n -3: must be at least 1"),
        (["rollouts", "--action-noise", "-1"], "error: --action-noise -1.0: must be at least"),
        (["demos", "--n-demos", "0"], "error: --n-demos 0: must be at least 1"),
        (["demos", "--action-noise", "-0.1"], "error: --action-noise -0.1: must be at least 0"),
        (["fidelity", "--k", "0"], "error: --k 0: must be at least 1"),
        (["train-policy", "--steps", "0"], "error: --steps 0: must be at least 1"),
        (["evaluate", "--policy", "/nonexistent"], "error: --policy /nonexistent: must be an"),
        (
            ["evaluate", "--residual", "/nonexistent"],
            "error: --residual /nonexistent: has no residual/manifest.json: train it with",
        ),
        (["train-world-model", "--data", "/nonexistent.hdf5"], "error: --data /nonexistent.hdf5"),
        (["rollouts", "--condition", "moon"], "error: --condition moon: must be one of nominal"),
        (["rollouts", "--residual", "/nonexistent"], "error: --residual /nonexistent: has no"),
        (["fidelity", "--residual", "/nonexistent"], "error: --residual /nonexistent: has no"),
    ],
)
def test_bad_values_get_one_line_before_any_work(
    args: list[str], message: str, tmp_path: Path, one_line_error: Callable[[list[str], str], None]
) -> None:
    one_line_error(["task", "nut-square", *args, "--root", str(tmp_path)], message)
    assert not any(tmp_path.iterdir())  # nothing was written
