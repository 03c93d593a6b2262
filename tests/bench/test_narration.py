"""The narration benchmark end to end: numbers recomputed independently, resumption, outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ups import tasks
from ups.bench.episodes import generate_episode
from ups.bench.narration import NarrationConfig, run_narration_benchmark
from ups.bench.policy_model import default_policy_model
from ups.bench.verifier_noise import VerifierNoiseModel
from ups.conformal import (
    ForewarnPredictor,
    SequenceConformalPredictor,
    coverage_audit,
    episode_score,
    evaluate_batch,
    prediction_set,
)
from ups.conformal.batch import EpisodeBatch
from ups.records import read_records
from ups.types import Episode, ScoredEpisode

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_results_match_an_independent_computation(tmp_path: Path) -> None:
    config = NarrationConfig(task="nut_square", epsilon=0.15)
    result = run_narration_benchmark(config, VerifierNoiseModel(), tmp_path, progress=False)
    calibration = [
        ScoredEpisode.from_dict(r) for r in read_records(tmp_path / "scored/calibration.jsonl")
    ]
    test = [ScoredEpisode.from_dict(r) for r in read_records(tmp_path / "scored/test.jsonl")]
    assert (len(calibration), len(test)) == (80, 40)
    scores = sorted(episode_score(s.probs, s.episode.true_sets) for s in calibration)
    qhat = scores[int(np.ceil(81 * 0.85)) - 1]  # the 69th smallest of 80
    assert result.evaluation.qhat["CP"] == pytest.approx(qhat)
    covered = [
        all(
            labels <= prediction_set(p, qhat)
            for p, labels in zip(s.probs, s.episode.true_sets, strict=True)
        )
        for s in test
    ]
    assert result.evaluation.metrics["CP"]["overall"].coverage == pytest.approx(np.mean(covered))
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["qhat"]["CP"] == pytest.approx(qhat)
    assert set(saved["metrics"]) == {"Simple Set", "APS", "CP", "Forewarn"}
    assert saved["composition"]["calibration"]["n"] == 80
    for figure in ("uq_bars.png", "calibration_scores.png"):
        assert (tmp_path / figure).read_bytes()[:8] == PNG_MAGIC
    assert "| CP | overall |" in (tmp_path / "results.md").read_text()


class FakeInterruptedScorer(VerifierNoiseModel):
    """Dies after a few episodes, like a verifier process killed mid-run."""

    def __init__(self, budget: int) -> None:
        super().__init__()
        object.__setattr__(self, "_budget", [budget])

    def score(self, episode: Episode) -> ScoredEpisode:
        budget = self._budget  # type: ignore[attr-defined]
        if budget[0] == 0:
            raise KeyboardInterrupt
        budget[0] -= 1
        return super().score(episode)


def test_an_interrupted_run_resumes_to_the_same_result(tmp_path: Path) -> None:
    config = NarrationConfig(task="pnp_cup")
    with pytest.raises(KeyboardInterrupt):
        run_narration_benchmark(
            config, FakeInterruptedScorer(budget=25), tmp_path / "resumed", progress=False
        )
    assert len(list(read_records(tmp_path / "resumed/scored/calibration.jsonl"))) == 25
    resumed = run_narration_benchmark(
        config, VerifierNoiseModel(), tmp_path / "resumed", progress=False
    )
    fresh = run_narration_benchmark(
        config, VerifierNoiseModel(), tmp_path / "fresh", progress=False
    )
    assert resumed.evaluation == fresh.evaluation


def _iid_pool(n: int, model: VerifierNoiseModel, seed: int) -> EpisodeBatch:
    """i.i.d. nut_square episodes: random instruction, fresh samples, independent noise."""
    rng = np.random.default_rng(seed)
    task = tasks.get("nut_square")
    instructions = task.instructions
    policy = default_policy_model(task)
    episodes = [
        generate_episode(
            instructions[rng.integers(len(instructions))],
            task.outcomes,
            policy,
            rng,
            episode_id=f"e{i}",
        )
        for i in range(n)
    ]
    return EpisodeBatch.from_episodes([model.score(e) for e in episodes])


def test_cp_keeps_coverage_where_an_overconfident_argmax_does_not() -> None:
    overconfident = VerifierNoiseModel(collapse_rate=0.7, none_aversion=0.6, noise=1.0)
    pool = _iid_pool(600, overconfident, seed=11)
    audit = coverage_audit(
        pool, lambda: SequenceConformalPredictor(0.15), 80, np.random.default_rng(0), n_splits=400
    )
    assert audit.within_bounds(z=4.0), audit.to_dict()
    forewarn = evaluate_batch(ForewarnPredictor(), pool)
    # a singleton can never hold both intents of an ambiguous instruction, and an overconfident
    # argmax backs a failing sample when none is right: far below the 85% that CP certifies
    argmax_coverage = float(np.all(forewarn.covered_all, axis=-1).mean())
    assert argmax_coverage < 0.6
