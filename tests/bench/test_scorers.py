"""Episode scorers: the language-model verifier query by query, and unscorable episodes."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from ups import tasks
from ups.bench.collect import ScoringRecords, Unscorable, score_episodes, score_one
from ups.bench.episodes import generate_split
from ups.bench.policy_model import default_policy_model
from ups.bench.scorers import (
    LanguageModelScorer,
    UnscorableEpisodeError,
    build_episode_scorer,
)
from ups.bench.verifier_noise import VerifierNoiseModel
from ups.types import Query
from ups.verify.backends.base import ChoiceDistribution
from ups.verify.conversation import Usage
from ups.verify.errors import VerifierReplyError
from ups.verify.scores import ScoreResult, build_score_function

NUT_SQUARE = tasks.get("nut_square")
EPISODES = generate_split(NUT_SQUARE, "test", default_policy_model(NUT_SQUARE), seed=0)[:6]


class FakeFlakyScore:
    """Scores the place phase uniformly but cannot score grasp queries of odd episodes."""

    name = "fake"

    def __init__(self) -> None:
        self.calls = 0

    def score(self, query: Query) -> ScoreResult:
        self.calls += 1
        if query.phase == "grasp" and query.n_options % 2 == 1:
            raise VerifierReplyError("vanilla_score", "fake-model", "A: 0.5", "missing options", 3)
        n = query.n_options
        return ScoreResult(tuple([1 / n] * n), Usage(1, 10, 2))


def test_unscorable_episodes_are_recorded_not_invented(tmp_path: Path) -> None:
    function = FakeFlakyScore()
    scorer = LanguageModelScorer(function, "fake")
    path = tmp_path / "scored.jsonl"
    outcome = score_episodes(EPISODES, scorer, path, progress=False)
    unscorable = {e.episode_id for e in EPISODES if e.queries[0].n_options % 2 == 1}
    assert set(outcome.failures) == unscorable and unscorable
    assert "missing options" in next(iter(outcome.failures.values()))
    assert [s.episode.episode_id for s in outcome.scored] == [
        e.episode_id for e in EPISODES if e.episode_id not in unscorable
    ]
    first = outcome.scored[0]
    assert first.usage == {"calls": 2.0, "prompt_tokens": 20.0, "completion_tokens": 4.0}
    calls = function.calls
    again = score_episodes(EPISODES, scorer, path, progress=False)  # resumed: nothing to redo
    assert function.calls == calls and again == outcome
    with pytest.raises(UnscorableEpisodeError, match="could not be scored"):
        scorer.score(next(e for e in EPISODES if e.episode_id in unscorable))


def test_local_model_logits_scorer_equals_the_score_function(tmp_path: Path) -> None:
    cache = tmp_path / "responses.sqlite3"
    scorer = build_episode_scorer("llm:local:smollm2", score="logits", cache_path=cache)
    scored = scorer.score(EPISODES[0])
    direct = build_score_function("logits", "local:smollm2", cache_path=cache, cache_mode="ro")
    for query, probs in zip(EPISODES[0].queries, scored.probs, strict=True):
        np.testing.assert_allclose(probs, direct.score(query).probs)
    assert scored.scorer == "logits (local:smollm2)"
    assert scored.usage["calls"] == EPISODES[0].n_queries


def test_unknown_verifier_names_the_choices() -> None:
    with pytest.raises(ValueError, match="llm:<backend>"):
        build_episode_scorer("gpt")
    assert isinstance(build_episode_scorer("noise-model:seed=2"), VerifierNoiseModel)


class FakeLetterlessBackend:
    """Reports next-token log-probabilities for none of the option letters."""

    name = "fake:letterless"
    model = "letterless"

    def complete(self, prompt: object, **_: object) -> object:
        raise AssertionError("the logits score does not generate text")

    def choice_distribution(self, prompt: object, candidates: object) -> ChoiceDistribution:
        letters = tuple(candidates)  # type: ignore[arg-type]
        return ChoiceDistribution(letters, (None,) * len(letters), prompt_tokens=7)


def test_a_distribution_without_any_option_is_an_unscorable_episode(tmp_path: Path) -> None:
    """It once surfaced as a bare ValueError and ended the whole benchmark."""
    from ups.verify.scores import score_function

    scorer = LanguageModelScorer(score_function("logits", FakeLetterlessBackend()), "fake")  # type: ignore[arg-type]
    with pytest.raises(UnscorableEpisodeError, match="none of the candidates"):
        scorer.score(EPISODES[0])
    outcome = score_episodes(EPISODES[:2], scorer, tmp_path / "scored.jsonl", progress=False)
    assert outcome.scored == [] and set(outcome.failures) == {e.episode_id for e in EPISODES[:2]}


def test_results_handed_back_by_workers_are_recorded_like_scores_made_here(
    tmp_path: Path,
) -> None:
    """A worker returns an unscorable episode as a value, since an exception with its own
    constructor does not survive pickling; recorded in order, the files are score_episodes'."""
    with pytest.raises(TypeError):  # why Unscorable exists
        pickle.loads(pickle.dumps(UnscorableEpisodeError("e", "why")))
    scorer = LanguageModelScorer(FakeFlakyScore(), "fake")
    results = [pickle.loads(pickle.dumps(score_one(scorer, e))) for e in EPISODES]
    unscorable = {e.episode_id for e in EPISODES if e.queries[0].n_options % 2 == 1}
    assert {r.episode_id for r in results if isinstance(r, Unscorable)} == unscorable
    records = ScoringRecords(EPISODES, tmp_path / "workers" / "scored.jsonl")
    assert records.missing == EPISODES
    for result in results:
        records.record(result)
    here = score_episodes(EPISODES, scorer, tmp_path / "here" / "scored.jsonl", progress=False)
    assert records.outcome() == here
    for name in ("scored.jsonl", "scored.failures.jsonl"):
        assert (tmp_path / "workers" / name).read_bytes() == (tmp_path / "here" / name).read_bytes()
    assert ScoringRecords(EPISODES, tmp_path / "workers" / "scored.jsonl").missing == []
