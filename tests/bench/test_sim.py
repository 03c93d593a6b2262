"""The simulated benchmark on a tiny configuration: every step, resumption, the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ups.bench.sim import SimBenchConfig, SimBenchmark, scenarios
from ups.records import read_records
from ups.steer.evaluation import summarize_by
from ups.steer.steerer import Steerer
from ups.steer.trace import ExecutionTrace

TINY = SimBenchConfig.quick(
    n_calibration=1, n_test=1, k=2, methods=("base",), horizons=(("grasp", 32), ("place", 48))
)


def test_scenarios_follow_the_paper_split() -> None:
    full = {split: scenarios(SimBenchConfig(), split) for split in ("calibration", "test")}
    assert (len(full["calibration"]), len(full["test"])) == (80, 40)
    seeds = {s.spec.seed for split in full.values() for s in split}
    assert len(seeds) == 120  # fresh, distinct initial states
    for scenario in full["test"]:
        assert scenario.spec.user_intent in scenario.plausible_intents


def test_tiny_run_resumes_after_an_interruption(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs: list[str] = []
    original = Steerer.run

    def counting_run(self: Steerer, spec, user, rng):  # type: ignore[no-untyped-def]
        runs.append(spec.execution_id)
        return original(self, spec, user, rng)

    monkeypatch.setattr(Steerer, "run", counting_run)
    first = SimBenchmark(TINY, tmp_path, progress=False).run_all()
    traces_file = tmp_path / "traces" / "base.jsonl"
    traces = [ExecutionTrace.from_dict(r) for r in read_records(traces_file)]
    assert len(traces) == 2 and len(runs) == 2
    # the report is recomputed from the stored traces alone
    expected = {
        m: {c: s.to_dict() for c, s in by.items()} for m, by in summarize_by(traces).items()
    }
    assert first["steering"] == expected
    # interrupt: lose the last trace, then resume: only that execution runs again
    lines = traces_file.read_text().splitlines()
    traces_file.write_text(lines[0] + "\n")
    second = SimBenchmark(TINY, tmp_path, progress=False).run_all()
    assert len(runs) == 3 and runs[-1] == traces[1].execution_id
    assert second["steering"] == first["steering"]
    assert second["uq"] == first["uq"]
    saved = json.loads((tmp_path / "results.json").read_text())
    assert set(saved["uq"]) == {"logits"}
    assert (tmp_path / "steering.png").exists() and (tmp_path / "results.md").exists()
    episodes = list(read_records(tmp_path / "episodes" / "calibration.jsonl"))
    assert len(episodes) == 2 and all(len(e["queries"]) == 2 for e in episodes)
