"""``ups reproduce sim --quick``: every step runs once, on the models the run itself trains."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console
from typer.testing import CliRunner

from ups.bench.reproduce import STEPS_FILE, ReproduceConfig, Reproduction
from ups.cli.main import app
from ups.records import read_records
from ups.runs import RunDirMismatchError
from ups.tasks.base import FidelityMeasure
from ups.tasks.nut_square import pipeline

# The whole pipeline end to end, toy-sized: minutes of training and simulation. Outside the
# default suite; `make test-slow` (run by .ci/run after `make test`) runs it.
pytestmark = pytest.mark.slow

STEPS = (
    "demos",
    "policy",
    "evaluation",
    "policy_ensemble",
    "rollouts",
    "world_model",
    "interleaved",
    "finetune",
    "held_out",
    "fidelity",
    "bench_learned",
    "bench_simulator",
    "bench_learn",
)


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("reproduce") / "run"
    result = CliRunner().invoke(
        app, ["reproduce", "sim", "--quick", "--root", str(folder), "--no-progress"]
    )
    assert result.exit_code == 0, result.output + repr(result.exception)
    return folder


def _quiet() -> Console:
    return Console(quiet=True)


def test_every_step_finishes_once_in_order(root: Path) -> None:
    records = list(read_records(root / STEPS_FILE))
    assert tuple(r["step"] for r in records) == STEPS
    by_step = {r["step"]: r for r in records}
    quick = pipeline.PipelineConfig.quick()
    assert quick.policy is not None
    assert by_step["evaluation"]["episodes"] == quick.evaluation_episodes
    assert by_step["rollouts"]["episodes"] == quick.n_rollouts
    # the world model saw the demos and the rollouts; the fine-tune the interleaved ones too
    assert by_step["world_model"]["trajectories"] == quick.n_demos + quick.n_rollouts
    assert by_step["finetune"]["trajectories"] == (
        quick.n_demos + quick.n_rollouts + quick.n_interleaved
    )
    assert by_step["policy"]["steps"] == quick.policy["train"]["steps"]
    report = (root / "report.md").read_text()
    for step in STEPS:
        assert f"**{step}**" in report


def _agreement(report: dict[str, Any]) -> float:
    phases = report["proposals"]
    return sum(p["agreement"] * p["compared"] for p in phases) / sum(p["compared"] for p in phases)


def test_benchmarks_use_the_reproduced_models(root: Path) -> None:
    fidelity = {r["step"]: r for r in read_records(root / STEPS_FILE)}["fidelity"]
    # the world model kept for steering is the one whose proposals narrated more faithfully
    candidates = {"base": root / "world_model", "finetuned": root / "world_model_finetuned"}
    best = max(candidates, key=lambda name: _agreement(fidelity["measures"][name]))
    assert fidelity["selected"] == str(candidates[best])
    for world_model in ("learned", "simulator"):
        manifest = json.loads((root / f"bench-{world_model}" / "manifest.json").read_text())
        proposer = manifest["config"]["steering"]["proposer"]
        assert proposer["world_model"] == world_model
        assert proposer["policy_dir"] == str(root / "policy")
        assert proposer["world_model_dir"] == fidelity["selected"]
        assert (root / f"bench-{world_model}" / "results.md").exists()
    learn = json.loads((root / "bench-learn" / "manifest.json").read_text())["config"]
    assert learn["ensemble"] == [str(root / "policy_ensemble" / f"seed-{s}") for s in (1, 2)]
    assert learn["steering"]["proposer"]["policy_dir"] == str(root / "policy")
    assert (root / "bench-learn" / "results.md").exists()
    fine_tune = json.loads((root / "world_model_finetuned" / "manifest.json").read_text())
    assert fine_tune["config"]["init"] == str(root / "world_model")


def test_a_rerun_redoes_only_the_unfinished_steps(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    records = list(read_records(root / STEPS_FILE))
    # an interruption during the fidelity step: its record and the later ones are missing
    kept = records[: STEPS.index("fidelity")]
    (root / STEPS_FILE).write_text("".join(json.dumps(r) + "\n" for r in kept))
    calls: list[str] = []

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("a finished step ran again")

    monkeypatch.setattr(pipeline, "train_policy", forbidden)
    monkeypatch.setattr(pipeline, "collect_policy_rollouts", forbidden)
    original = pipeline.measure_fidelity

    def counted(*args: object, **kwargs: object) -> FidelityMeasure:
        calls.append("fidelity")
        return original(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline, "measure_fidelity", counted)
    episodes = root / "bench-learned" / "episodes" / "calibration.jsonl"
    before = episodes.read_text()
    Reproduction(ReproduceConfig.quick(), root, _quiet(), progress=False).run_all()
    assert calls == ["fidelity", "fidelity"]  # the base and the fine-tuned world model
    assert tuple(r["step"] for r in read_records(root / STEPS_FILE)) == STEPS
    # the benchmark step resumed from its stored episodes instead of collecting them again
    assert episodes.read_text() == before


def test_another_configuration_in_the_same_folder_is_refused(root: Path) -> None:
    quick = ReproduceConfig.quick()
    other = replace(quick, bench=replace(quick.bench, seed=1))
    with pytest.raises(RunDirMismatchError, match="another configuration"):
        Reproduction(other, root, _quiet(), progress=False)
