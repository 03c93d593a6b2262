"""``ups bench learn``: the collection stream, the shared budget, the report's arithmetic, and
(slow) a tiny end-to-end run on the simulator."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ups import tasks
from ups.bench.learn import (
    STREAM_SEED_BASE,
    WATCHED_SEED_BASE,
    LearnBenchConfig,
    LearnBenchmark,
    collection_stream,
    effort_summary,
    mode_balance,
    watched_stream,
)
from ups.bench.sim import SimScenario, scenarios
from ups.config import SettingError
from ups.imagine.protocols import Narration
from ups.learn.dagger import TrajectorySummary
from ups.records import read_records
from ups.steer.interventions import InterventionRecord
from ups.steer.trace import ExecutionTrace

NO_ENSEMBLE = replace(
    LearnBenchConfig(), collectors=("ups", "hg_dagger"), deployments=("base",), watched_runs=0
)


def test_the_stream_alternates_categories_on_fresh_states_and_calibration_instructions() -> None:
    config = replace(NO_ENSEMBLE, stream=12)
    stream = collection_stream(config)
    assert len(stream) == 12
    assert [s.spec.category for s in stream[:4]] == [
        "straightforward", "ambiguous", "straightforward", "ambiguous",
    ]  # fmt: skip
    assert [s.spec.seed for s in stream] == [STREAM_SEED_BASE + i for i in range(12)]
    test = scenarios(config.sim("nominal", ("base",)), "test")
    calibration = scenarios(config.sim("nominal", ("base",)), "calibration")
    assert not {s.spec.instruction for s in stream} & {s.spec.instruction for s in test}
    assert {s.spec.instruction for s in stream} <= {s.spec.instruction for s in calibration}
    every_seed = {s.spec.seed for s in [*test, *calibration]}
    assert not {s.spec.seed for s in stream} & every_seed
    assert len(
        {s.seeds(0).steering for s in stream} | {s.seeds(0).steering for s in test}
    ) == 12 + len(test)
    # the watched runs: the same instructions on states and steering seeds of their own
    watched = watched_stream(replace(config, watched_runs=5, watched_condition="nominal"))
    assert [s.spec.execution_id for s in watched] == [f"watched/{i:03d}" for i in range(5)]
    assert [s.spec.seed for s in watched] == [WATCHED_SEED_BASE + i for i in range(5)]
    assert not {s.spec.seed for s in watched} & ({s.spec.seed for s in stream} | every_seed)
    steering = {s.seeds(0).steering for s in [*stream, *test]}
    assert not {s.seeds(0).steering for s in watched} & steering


def test_settings_are_checked_before_anything_runs(tmp_path: Path) -> None:
    with pytest.raises(SettingError, match="needs hg_dagger among the collectors"):
        replace(NO_ENSEMBLE, collectors=("ups",), deployments=("hg_dagger+residual",))
    with pytest.raises(SettingError, match="collection_condition = 'moon'"):
        replace(NO_ENSEMBLE, collection_condition="moon")
    with pytest.raises(SettingError, match=r"budget = 7: must be at most the stream \(6\)"):
        replace(NO_ENSEMBLE, stream=6, budget=7)
    with pytest.raises(SettingError, match="watched_condition = 'moon'"):
        replace(NO_ENSEMBLE, watched_condition="moon")
    with pytest.raises(SettingError, match="watched_runs = -1: must be at least 0"):
        replace(NO_ENSEMBLE, watched_runs=-1)
    with pytest.raises(SettingError, match="is not a world-model folder"):
        replace(NO_ENSEMBLE, world_model_after=str(tmp_path))
    resolution = replace(NO_ENSEMBLE.steering.resolution, teleoperated_phases=("carry",))
    with pytest.raises(SettingError, match="teleoperated_phases = 'carry'"):
        replace(NO_ENSEMBLE, steering=replace(NO_ENSEMBLE.steering, resolution=resolution))
    policy = str(tasks.get("nut_square").simulated().shipped_models()["policy"])
    with pytest.raises(SettingError, match="an ensemble of >= 3"):
        LearnBenchmark(replace(LearnBenchConfig(), ensemble=(policy,)), tmp_path / "run")
    with pytest.raises(SettingError, match="give the demonstrations to calibrate it"):
        LearnBenchmark(replace(LearnBenchConfig(), ensemble=(policy, policy)), tmp_path / "run")
    assert not (tmp_path / "run").exists()
    # the defaults need nothing: the shipped members come with their threshold
    members = LearnBenchmark(LearnBenchConfig(), tmp_path / "ok", progress=False).ensemble_members()
    assert [Path(m).name for m in members] == ["seed-1", "seed-2"]


def test_only_ups_after_learning_imagines_with_the_world_model_after(tmp_path: Path) -> None:
    """The world model fine-tuned on UPS's corrected policy serves UPS's re-deployment; the
    runs before learning and the DAgger baselines' stay as they were (comparable, resumable)."""
    from ups.learn.training import GATE_DIR, RESIDUAL_DIR

    after = tmp_path / "world_model"
    after.mkdir()
    (after / "config.json").write_text("{}")
    config = replace(NO_ENSEMBLE, world_model_after=str(after))
    plain = LearnBenchmark(NO_ENSEMBLE, tmp_path / "plain", progress=False)
    swapped = LearnBenchmark(config, tmp_path / "swapped", progress=False)
    for run in (plain, swapped):
        for collector in ("ups", "hg_dagger"):
            for part in (RESIDUAL_DIR, GATE_DIR):
                (run.residual_dir(collector) / part).mkdir(parents=True)
                (run.residual_dir(collector) / part / "manifest.json").write_text("{}")

    def proposer(run: LearnBenchmark, variant: str) -> Any:
        return run.benchmark("shifted", variant).config.steering.proposer

    assert proposer(swapped, "before") == proposer(plain, "before")
    assert proposer(swapped, "hg_dagger") == proposer(plain, "hg_dagger")
    assert proposer(plain, "ups").world_model_dir == ""
    assert proposer(swapped, "ups") == replace(proposer(plain, "ups"), world_model_dir=str(after))


@dataclass(frozen=True)
class FakeCollection:
    """A collection job whose trajectory ``i`` had an intervention when ``i`` is in ``hits``."""

    hits: frozenset[int]

    def start(self) -> Callable[[SimScenario], dict[str, Any]]:
        def run(scenario: SimScenario) -> dict[str, Any]:
            ran.append(scenario.spec.execution_id)
            index = int(scenario.spec.execution_id.split("/")[1])
            return {"execution_id": scenario.spec.execution_id, "intervened": index in self.hits}

        return run


ran: list[str] = []


def test_collection_stops_at_the_budget_and_resumes_without_rerunning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = replace(NO_ENSEMBLE, stream=10, budget=2)
    job = FakeCollection(frozenset({1, 4, 6}))
    monkeypatch.setattr(
        LearnBenchmark,
        "_collection_job",
        lambda self, collector: (job, lambda scenario, result, name: {**result, "steps": 5}),
    )
    ran.clear()
    lines = LearnBenchmark(config, tmp_path, progress=False).collect("ups")
    # trajectories 0..4 ran: the second intervention (4) spends the budget of 2
    assert [r["execution_id"] for r in lines] == [f"collect/{i:03d}" for i in range(5)]
    assert ran == [f"collect/{i:03d}" for i in range(5)]
    stored = list(read_records(tmp_path / "collect" / "ups" / "trajectories.jsonl"))
    assert stored == lines
    # an interrupted run (the last two lines lost) runs only what is missing
    path = tmp_path / "collect" / "ups" / "trajectories.jsonl"
    path.write_text("".join(line + "\n" for line in path.read_text().splitlines()[:3]))
    ran.clear()
    again = LearnBenchmark(config, tmp_path, progress=False).collect("ups")
    assert ran == ["collect/003", "collect/004"] and again == lines


def _trace(success: bool, intent: str) -> ExecutionTrace:
    return ExecutionTrace(
        execution_id="x",
        task="nut_square",
        method="base",
        instruction="i",
        category="straightforward",
        user_intent=intent,
        phases=(),
        success=success,
        final_outcome=Narration("the nut is on the peg", "left"),
    )


def test_effort_and_mode_balance_arithmetic() -> None:
    first = {"intervened": True, "effort": 0.5, "success": True, "intervention_steps": 50}
    second = {"intervened": False, "effort": 0.01, "success": False, "intervention_steps": 0}
    summary = effort_summary([{**first, "steps": 100}, {**second, "steps": 100}], budget=1)
    assert summary["effort_rate"] == pytest.approx(0.255)
    assert summary["intervention_trajectories"] == 1
    assert (summary["steps"], summary["success"]) == (200, 0.5)
    traces = [_trace(True, "left"), _trace(True, "left"), _trace(True, "right")]
    traces.append(_trace(False, "right"))
    outcomes = tasks.get("nut_square").outcomes
    assert mode_balance(traces, outcomes) == {"left": 2, "right": 1}
    assert np.isnan(effort_summary([], 1)["effort_rate"])


def test_a_method_whose_records_cannot_teach_a_gate_is_reported_not_trained(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A toy policy that always fails makes every recorded step an intervention: no gate can
    be learned, so that method's residual row is skipped and the report says why."""
    from learn.synthetic import records

    for record in records(3, 10, seed=0):
        flagged = replace(record, flags=np.ones_like(record.flags))
        flagged.save(
            tmp_path / "collect" / "hg_dagger" / "records" / f"{record.execution_id[-3:]}.npz"
        )
    monkeypatch.setattr(LearnBenchmark, "collect", lambda self, collector: [])
    benchmark = LearnBenchmark(NO_ENSEMBLE, tmp_path, progress=False)
    assert benchmark.train("hg_dagger") is None
    assert benchmark.traces("shifted", "hg_dagger+residual") == []
    assert "the gate needs steps where a person" in benchmark._unavailable["hg_dagger"]
    assert not (tmp_path / "residual" / "hg_dagger").exists()


@dataclass(frozen=True)
class FakeWatching:
    """Watched runs of four steps; the person steps in for the last two steps of run 1 only."""

    task: str
    seed: int
    condition: str
    method: str
    policy_dir: str = ""

    def start(self) -> Callable[[SimScenario], tuple[InterventionRecord, TrajectorySummary]]:
        def run(scenario: SimScenario) -> tuple[InterventionRecord, TrajectorySummary]:
            ran.append(scenario.spec.execution_id)
            index = int(scenario.spec.execution_id.split("/")[1])
            flags = np.zeros(4, dtype=bool)
            flags[2:] = index == 1
            steps = np.full((4, 2), float(index), dtype=np.float32)
            record = InterventionRecord(
                scenario.spec.execution_id, "trajectory", steps, steps[:, :1], steps[:, :1], flags
            )
            summary = TrajectorySummary(scenario.spec.seed, 4, int(flags.sum()), 1, True)
            return record, summary

        return run


def test_watched_runs_keep_the_ones_without_a_takeover_and_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("ups.bench.learn.DaggerCollection", FakeWatching)
    config = replace(NO_ENSEMBLE, watched_runs=3)
    ran.clear()
    kept = LearnBenchmark(config, tmp_path, progress=False).watched()
    assert ran == ["watched/000", "watched/001", "watched/002"]
    # run 1 had a takeover: its steps are not "the robot needed nobody"
    assert [r.execution_id for r in kept] == ["watched/000", "watched/002"]
    assert all(r.monitored and not r.flags.any() for r in kept)
    lines = list(read_records(tmp_path / "watched" / "runs.jsonl"))
    assert [line["intervened"] for line in lines] == [False, True, False]
    # a rerun (the last line lost) runs only the missing run and returns the same records
    log = tmp_path / "watched" / "runs.jsonl"
    log.write_text("".join(line + "\n" for line in log.read_text().splitlines()[:2]))
    ran.clear()
    again = LearnBenchmark(config, tmp_path, progress=False).watched()
    assert ran == ["watched/002"]
    assert [r.execution_id for r in again] == ["watched/000", "watched/002"]
    # and none are run or added without watched runs
    assert LearnBenchmark(NO_ENSEMBLE, tmp_path / "none", progress=False).watched() == []
