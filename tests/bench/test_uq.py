"""The UQ evaluation helpers: informativeness by hand, empty splits."""

from __future__ import annotations

import pytest

from ups import tasks
from ups.bench.episodes import generate_split
from ups.bench.policy_model import default_policy_model
from ups.bench.uq import UQSettings, evaluate_uq, informativeness, uq_notes
from ups.bench.verifier_noise import VerifierNoiseModel
from ups.types import Category, Episode, Query, ScoredEpisode

NUT_SQUARE = tasks.get("nut_square")
EPISODES = generate_split(NUT_SQUARE, "calibration", default_policy_model(NUT_SQUARE), seed=0)


def _uniform(episode: Episode) -> ScoredEpisode:
    return ScoredEpisode(
        episode, tuple(tuple([1 / q.n_options] * q.n_options) for q in episode.queries)
    )


def test_informativeness_by_hand() -> None:
    query = Query.from_narrations("instr", ["left", "right"])  # 3 options
    episode = Episode((query, query), (frozenset({0}), frozenset({0, 1})), Category.AMBIGUOUS)
    scored = ScoredEpisode(episode, ((0.7, 0.2, 0.1), (0.3, 0.3, 0.4)))
    # gaps: 0.7 - 1/3 and 0.6 - 2/3; mean = (0.7 + 0.6 - 1) / 2
    assert informativeness([scored])["true_mass_over_uniform"] == pytest.approx(0.15)


def test_uniform_scores_are_flagged_and_the_noise_model_is_not() -> None:
    uniform = [_uniform(e) for e in EPISODES]
    assert not informativeness(uniform)["informative"]
    assert any(
        "no measurable information" in note
        for note in uq_notes(evaluate_uq(uniform, uniform, UQSettings()))
    )
    noisy = [VerifierNoiseModel().score(e) for e in EPISODES]
    assert informativeness(noisy)["informative"]


def test_nothing_to_calibrate_gives_no_metrics() -> None:
    evaluation = evaluate_uq([], [_uniform(EPISODES[0])], UQSettings())
    assert evaluation.metrics == {} and evaluation.composition["test"]["n"] == 1
    assert any("No metrics" in note for note in uq_notes(evaluation))


def test_informativeness_per_phase_by_hand() -> None:

    grasp = Query.from_narrations("i", ["g", "m"], phase="grasp")  # 3 options
    place = Query.from_narrations("i", ["l", "r"], phase="place")  # 3 options
    episode = Episode((grasp, place), ({0}, {1}), Category.STRAIGHTFORWARD, episode_id="e")
    scored = ScoredEpisode(episode, ((1.0, 0.0, 0.0), (0.5, 0.25, 0.25)))
    info = informativeness([scored])
    # grasp: 1 - 1/3; place: 0.25 - 1/3; overall their mean
    assert info["by_phase"]["grasp"]["true_mass_over_uniform"] == pytest.approx(2 / 3)
    assert info["by_phase"]["place"]["true_mass_over_uniform"] == pytest.approx(0.25 - 1 / 3)
    assert info["true_mass_over_uniform"] == pytest.approx((2 / 3 + 0.25 - 1 / 3) / 2)
