"""The simulated benchmark on a tiny configuration: every step and every method, resumption, the
report."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest

from ups import tasks
from ups.bench.sim import SimBenchConfig, SimBenchmark, scenario_seeds, scenarios
from ups.config import SettingError, with_overrides
from ups.conformal.metrics import OVERALL
from ups.parallel import Parallelism
from ups.records import read_records
from ups.steer.evaluation import summarize_by
from ups.steer.steerer import Steerer
from ups.steer.trace import ExecutionTrace

QUICK = SimBenchConfig.quick()
TINY = with_overrides(
    QUICK,
    {
        "n_calibration": 1,
        "methods": ("base", "forewarn", "ups"),
        "steering": {"proposer": {"k": 2, "horizons": (("grasp", 32), ("place", 48))}},
    },
)


def test_scenarios_follow_the_paper_split() -> None:
    full = {split: scenarios(SimBenchConfig(), split) for split in ("calibration", "test")}
    assert (len(full["calibration"]), len(full["test"])) == (80, 40)
    seeds = {s.spec.seed for split in full.values() for s in split}
    assert len(seeds) == 120  # fresh, distinct initial states
    for scenario in full["test"]:
        assert scenario.spec.user_intent in scenario.plausible_intents
        # every seed of a scenario comes from one function of (run seed, split, index)
        assert scenario.seeds(0) == scenario_seeds(0, "test", scenario.index)
        assert scenario.spec.metadata["split"] == "test"


def test_settings_are_checked_before_anything_runs() -> None:
    with pytest.raises(SettingError, match=r"epsilon = 1\.5"):
        with_overrides(SimBenchConfig(), {"steering": {"calibration": {"epsilon": 1.5}}})
    with pytest.raises(SettingError, match="llm = 'nonsense:thing'"):
        with_overrides(SimBenchConfig(), {"steering": {"verifier": {"llm": "nonsense:thing"}}})
    with pytest.raises(SettingError, match="world_model = 'dreamer'"):
        with_overrides(SimBenchConfig(), {"steering": {"proposer": {"world_model": "dreamer"}}})
    with pytest.raises(SettingError, match="methods"):
        replace(SimBenchConfig(), methods=("base", "magic"))
    with pytest.raises(SettingError, match="task = 'pnp_cup'"):
        replace(SimBenchConfig(), task="pnp_cup")  # narration only: no simulator
    real = {"calibration": {"calibrate_on": "real"}}
    with pytest.raises(SettingError, match="calibrate_on = 'real': needs a learned world model"):
        with_overrides(SimBenchConfig(), {"steering": {**real, "proposer": {"oracle": False}}})
    with pytest.raises(SettingError, match="calibrate_on = 'real'"):
        with_overrides(
            SimBenchConfig(), {"steering": {**real, "proposer": {"world_model": "simulator"}}}
        )
    with pytest.raises(SettingError, match="teleoperated_phases = 'reach'"):
        with_overrides(
            SimBenchConfig(), {"steering": {"resolution": {"teleoperated_phases": ["reach"]}}}
        )
    assert SimBenchConfig().task == tasks.default_simulated()


@pytest.fixture(scope="module")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory of the tiny configuration with its labelled episodes collected."""
    run_dir = tmp_path_factory.mktemp("sim") / "run"
    benchmark = SimBenchmark(TINY, run_dir, progress=False)
    for split in ("calibration", "test"):
        benchmark.episodes(split)
    return run_dir


@pytest.mark.slow  # every method steered in the simulator, twice: about 2 minutes on one core
def test_tiny_run_of_every_method_resumes_after_an_interruption(
    collected: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs: list[str] = []
    original = Steerer.run

    def counting_run(self: Steerer, spec, user, rng):  # type: ignore[no-untyped-def]
        runs.append(f"{self.method.value}:{spec.execution_id}")
        return original(self, spec, user, rng)

    monkeypatch.setattr(Steerer, "run", counting_run)
    cache = tmp_path / "responses.sqlite3"
    first = SimBenchmark(TINY, collected, progress=False, cache_path=cache).run_all()
    traces = {
        method: [
            ExecutionTrace.from_dict(r)
            for r in read_records(collected / "traces" / f"{method}.jsonl")
        ]
        for method in TINY.methods
    }
    assert all(len(t) == 2 for t in traces.values()) and len(runs) == 6
    for method, ran in traces.items():
        assert {t.method for t in ran} == {method}
    # the verifiers were really consulted: every UPS and Forewarn phase has scores or says why
    for trace in [*traces["forewarn"], *traces["ups"]]:
        for phase in trace.phases:
            assert phase.probs or phase.verifier_error
            assert phase.usage.calls >= 1 or phase.verifier_error
    # the report is recomputed from the stored traces alone
    stored = [t for ran in traces.values() for t in ran]
    expected = {
        m: {c: s.to_dict() for c, s in by.items()}
        for m, by in summarize_by(stored, tasks.get(TINY.task).outcomes).items()
    }
    assert first["steering"] == expected
    assert set(first["steering"]) == {"base", "forewarn", "ups"}
    # interrupt: lose the last UPS trace, then resume: only that execution runs again
    ups_file = collected / "traces" / "ups.jsonl"
    lines = ups_file.read_text().splitlines()
    ups_file.write_text(lines[0] + "\n")
    second = SimBenchmark(TINY, collected, progress=False, cache_path=cache).run_all()
    assert len(runs) == 7 and runs[-1] == f"ups:{traces['ups'][1].execution_id}"
    assert second["steering"] == first["steering"]
    assert second["uq"] == first["uq"]
    saved = json.loads((collected / "results.json").read_text())
    assert set(saved["uq"]) == {"logits"}
    assert (collected / "steering.png").exists()
    assert (collected / "results.md").exists()
    episodes = list(read_records(collected / "episodes" / "calibration.jsonl"))
    assert len(episodes) == 2 and all(len(e["queries"]) == 2 for e in episodes)
    assert all(o["outcome"] for e in episodes for q in e["queries"] for o in q["options"][:-1])


def test_exported_episodes_name_their_command_and_models(collected: Path, tmp_path: Path) -> None:
    benchmark = SimBenchmark(TINY, collected, progress=False)
    manifest_path = benchmark.export_episodes(tmp_path / "export", "ups bench sim --quick")
    manifest = json.loads(manifest_path.read_text())
    assert manifest["command"] == "ups bench sim --quick"
    assert manifest["episodes"] == {"calibration": 2, "test": 2}
    shipped = tasks.get(TINY.task).simulated().shipped_models()
    for name in ("policy", "world_model"):
        weights = shipped[name] / "model.safetensors"
        expected = hashlib.sha256(weights.read_bytes()).hexdigest()
        assert manifest["weights_sha256"][name] == {"model.safetensors": expected}
    exported = list(read_records(tmp_path / "export" / "test.jsonl"))
    assert exported == list(read_records(collected / "episodes" / "test.jsonl"))


@pytest.mark.slow  # a worker pool of simulators: about 40 seconds on one core
def test_two_workers_write_the_records_of_one(tmp_path: Path) -> None:
    """Calibration episodes and closed-loop traces collected by two worker processes, in the
    one pass over both splits and the base policy that :meth:`run_all` makes, are, byte for
    byte, those of one process: each scenario carries its own seeds."""
    config = with_overrides(
        TINY,
        {
            "methods": ("base",),
            "steering": {"proposer": {"horizons": (("grasp", 16), ("place", 16))}},
        },
    )
    files: dict[int, dict[str, bytes]] = {}
    for workers in (1, 2):
        run_dir = tmp_path / f"workers-{workers}"
        benchmark = SimBenchmark(
            config, run_dir, progress=False, parallelism=Parallelism(workers=workers)
        )
        benchmark.run_all()
        assert list(benchmark.step_seconds) == [
            "collect, steer base",
            "score calibration",
            "score test",
        ]
        files[workers] = {
            str(p.relative_to(run_dir)): p.read_bytes()
            for p in sorted(run_dir.rglob("*"))
            if p.is_file() and p.parent.name in ("episodes", "traces", "scored", "logits")
        }
    assert files[1] == files[2]
    assert set(files[2]) == {
        "episodes/calibration.jsonl",
        "episodes/test.jsonl",
        "scored/logits/calibration.jsonl",
        "scored/logits/test.jsonl",
        "traces/base.jsonl",
    }
    traces = [json.loads(line) for line in files[2]["traces/base.jsonl"].splitlines()]
    assert [t["execution_id"] for t in traces] == ["test/000", "test/001"]  # scenario order


@pytest.mark.slow  # every sample replayed in the simulator: about 30 seconds on one core
def test_with_an_oracle_the_report_measures_coverage_against_real_outcomes(
    tmp_path: Path,
) -> None:
    config = with_overrides(
        TINY,
        {
            "methods": ("base",),
            "steering": {
                "proposer": {"oracle": True, "horizons": (("grasp", 16), ("place", 16))},
            },
        },
    )
    benchmark = SimBenchmark(config, tmp_path / "run", progress=False)
    episodes = benchmark.episodes("calibration")
    for episode in episodes:
        # K = 2 real outcomes and ensemble uncertainties per phase, recorded by the collection
        assert [len(keys) for keys in episode.metadata["sample_outcomes"]] == [2, 2]
        spread = episode.metadata["sample_uncertainty"]
        assert [len(u) for u in spread] == [2, 2] and min(min(u) for u in spread) > 0
    report = benchmark.report({"logits": benchmark.uq("logits")}, {})
    reality = report["reality"]["logits"]["metrics"]
    assert set(reality) == {"CP, imagined labels", "CP, real labels", "CP + uncertainty gate"}
    # the imagined-label coverage, computed episode by episode, is the UQ table's CP coverage
    cp = report["uq"]["logits"]["metrics"]["CP"]
    for category, metrics in reality["CP, imagined labels"].items():
        expected = cp[OVERALL if category == "all" else category]["coverage"]
        assert metrics["coverage_imagined"] == pytest.approx(expected)
    assert "## Coverage against real outcomes (logits" in (tmp_path / "run/results.md").read_text()
    assert (tmp_path / "run" / "logits_reality.png").exists()
