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
        ({"score": "majority"}, "score"),
        ({"llm": "nowhere:model"}, "llm"),
    ],
)
def test_bad_choices_are_refused_by_name(kwargs: dict[str, str], message: str) -> None:
    with pytest.raises(SettingError, match=message):
        VerifierConfig(**kwargs)
