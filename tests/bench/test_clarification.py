"""The clarification benchmark on a scripted verifier: every count by hand."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pytest

from ups import tasks
from ups.bench.clarification import ClarificationConfig, calibration_mismatch, run_clarification
from ups.bench.verifier_noise import VerifierNoiseModel
from ups.config import SettingError
from ups.records import read_records
from ups.types import Category, Episode, Query, ScoredEpisode
from ups.verify.backends.base import ChoiceDistribution, Completion, Prompt
from ups.verify.conversation import Usage
from ups.verify.scores import ScoreResult, ScoreSettings

PLACE = tasks.get("pnp_cup").outcomes.phase("place")


@dataclass
class FakeClarifyingBackend:
    """Asks a question naming both bins (or only one, when ``vague``) and rewrites the
    instruction into the side the user's answer names."""

    vague: bool = False
    name: str = "fake:clarify"
    model: str = "clarify"
    prompts: list[str] = field(default_factory=list)

    def complete(self, prompt: Prompt, **_: object) -> Completion:
        assert not isinstance(prompt, str)
        text = prompt[-1].content
        self.prompts.append(text)
        if "The user answered" not in text:
            question = "Which bin?" if self.vague else "The left bin or the right bin?"
            return Completion(question, 10, 3)
        side = "left" if "left" in text.split("The user answered")[1].lower() else "right"
        return Completion(f"Put the cup in the {side} bin.", 10, 5)

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        raise AssertionError("not used")


@dataclass
class FakeReadingScore:
    """Half on each bin for an instruction that names no side, all on the named bin else."""

    name: str = "fake"

    def score(self, query: Query) -> ScoreResult:
        probs = [0.0] * query.n_options
        named = [s for s in ("left", "right") if s in query.instruction]
        for option in query.options:
            if option.outcome in ("left", "right") and (not named or option.outcome in named):
                probs[option.index] = 1.0 / (len(named) or 2)
        return ScoreResult(tuple(probs), Usage(1, 1, 1))


def _calibration() -> list[ScoredEpisode]:
    query = Query.from_narrations("x", ["y"], outcomes=["left"], phase="place")
    episode = Episode((query,), (frozenset({0}),), Category.STRAIGHTFORWARD, episode_id="c")
    return [ScoredEpisode(episode, ((0.6, 0.4),))]  # score 0.4: q-hat 0.4 at epsilon 0.5


@pytest.mark.parametrize("vague", [False, True])
def test_cases_and_rates_by_hand(
    vague: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("ups.bench.clarification.score_function", lambda *_: FakeReadingScore())
    config = ClarificationConfig(task="pnp_cup", epsilon=0.5)
    backend = FakeClarifyingBackend(vague=vague)
    summary = run_clarification(config, backend, _calibration(), tmp_path)  # type: ignore[arg-type]
    ambiguous = {
        i.text for i in tasks.get("pnp_cup").split(0)["test"] if i.category is Category.AMBIGUOUS
    }
    assert summary["cases"] == 2 * len(ambiguous)  # each ambiguous instruction, both intents
    # q-hat 0.4 keeps only p >= 0.6: the half-half first scores give empty sets, which call
    # for help rather than a question, so nobody is asked
    cases = list(read_records(tmp_path / "cases.jsonl"))
    assert all(not c["asked"] for c in cases)
    assert summary["asked"] == 0.0


def test_a_question_that_names_both_sides_resolves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("ups.bench.clarification.score_function", lambda *_: FakeReadingScore())
    # one calibration score of 0.6: q-hat 0.6 keeps options with p >= 0.4 (both halves)
    query = Query.from_narrations("x", ["y"], outcomes=["left"], phase="place")
    episode = Episode((query,), (frozenset({0}),), Category.STRAIGHTFORWARD, episode_id="c")
    calibration = [ScoredEpisode(episode, ((0.4, 0.6),))]
    config = ClarificationConfig(task="pnp_cup", epsilon=0.5)
    summary = run_clarification(config, FakeClarifyingBackend(), calibration, tmp_path / "a")  # type: ignore[arg-type]
    assert summary["asked"] == 1.0 and summary["names_alternatives"] == 1.0
    assert summary["resolved_to_the_users_intent"] == 1.0
    vague = run_clarification(
        config,
        FakeClarifyingBackend(vague=True),
        calibration,
        tmp_path / "b",  # type: ignore[arg-type]
    )
    assert vague["names_alternatives"] == 0.0 and vague["resolved_to_the_users_intent"] == 1.0
    for case in read_records(tmp_path / "a" / "cases.jsonl"):
        assert case["intent"] in case["rewritten"] and len(case["second_set"]) == 1


def test_the_test_questions_are_scored_with_the_configured_readings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    asked: list[tuple[str, ScoreSettings]] = []

    def recording(name: str, backend: object, settings: ScoreSettings) -> FakeReadingScore:
        asked.append((name, settings))
        return FakeReadingScore()

    monkeypatch.setattr("ups.bench.clarification.score_function", recording)
    config = ClarificationConfig(task="pnp_cup", epsilon=0.5, intent_reading="reply")
    run_clarification(config, FakeClarifyingBackend(), _calibration(), tmp_path)  # type: ignore[arg-type]
    assert asked == [("bayesian_intent", ScoreSettings(intent_reading="reply"))]


def test_a_calibration_scored_another_way_is_named_with_the_option_to_pass(
    tmp_path: Path,
) -> None:
    manifest = tmp_path / "manifest.json"
    verifier = {
        "llm": "local:ups-verifier",
        "score": "bayesian_intent",
        "value_reading": "head",
        "intent_reading": "reply",
    }
    manifest.write_text(json.dumps({"config": {"verifier": verifier}}))
    config = ClarificationConfig(task="pnp_cup")
    assert calibration_mismatch(config, "local:ups-verifier", manifest) == (
        "was scored with intent_reading 'reply', not 'head': pass --intent-reading"
    )
    same = ClarificationConfig(task="pnp_cup", intent_reading="reply")
    assert calibration_mismatch(same, "local:ups-verifier", manifest) is None
    assert "with llm 'local:ups-verifier', not 'local:smollm2'" in str(
        calibration_mismatch(same, "local:smollm2", manifest)
    )
    # episodes the noise model scored (a test device, no language model) are not checked
    manifest.write_text(json.dumps({"config": {"verifier": asdict(VerifierNoiseModel())}}))
    assert calibration_mismatch(config, "local:smollm2", manifest) is None


def test_the_clarification_benchmark_checks_and_hands_on_the_same_readings() -> None:
    config = ClarificationConfig(intent_reading="branches", value_reading="tokens")
    assert config.settings() == ScoreSettings(value_reading="tokens", intent_reading="branches")
    with pytest.raises(SettingError, match="intent_reading"):
        ClarificationConfig(intent_reading="guess")
