"""The verifier's configuration: checked when chosen, and what it hands the score functions."""

from __future__ import annotations

import pytest

from ups.config import SettingError
from ups.verify.config import VerifierConfig
from ups.verify.scores import ScoreSettings


def test_the_value_reading_reaches_the_score_settings() -> None:
    assert VerifierConfig().settings() == ScoreSettings()
    assert VerifierConfig(value_reading="text").settings() == ScoreSettings(value_reading="text")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"value_reading": "digits"}, "value_reading"),
        ({"intent_reading": "guess"}, "intent_reading"),
        ({"score": "majority"}, "score"),
        ({"llm": "nowhere:model"}, "llm"),
    ],
)
def test_bad_choices_are_refused_by_name(kwargs: dict[str, str], message: str) -> None:
    with pytest.raises(SettingError, match=message):
        VerifierConfig(**kwargs)


def test_the_readings_are_keyword_only_so_the_backend_and_score_stay_positional() -> None:
    config = VerifierConfig("local:smollm2", "vanilla", intent_reading="reply")
    assert (config.llm, config.score, config.intent_reading) == (
        "local:smollm2",
        "vanilla",
        "reply",
    )
    with pytest.raises(TypeError):
        VerifierConfig("local:smollm2", "vanilla", "text")
