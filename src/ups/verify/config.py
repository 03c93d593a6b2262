"""Which verifier to use: a backend spec and a score function, checked when chosen."""

from __future__ import annotations

from dataclasses import dataclass, field

from ups.config import SettingError, one_of
from ups.verify.backends.spec import parse_spec
from ups.verify.paths import default_verifier
from ups.verify.scores import (
    DEFAULT_INTENT_READING,
    DEFAULT_VALUE_READING,
    INTENT_READING_HELP,
    INTENT_READINGS,
    SCORE_FUNCTIONS,
    VALUE_READING_HELP,
    VALUE_READINGS,
    ScoreSettings,
)


@dataclass(frozen=True)
class ScoreReadings:
    """How the score functions read the model's outputs: the two choices every configuration
    that scores with a language model exposes (and that a calibration must share with the
    episodes it is used on). Keyword-only, so a subclass's own fields stay positional."""

    value_reading: str = field(
        default=DEFAULT_VALUE_READING, kw_only=True, metadata={"help": VALUE_READING_HELP}
    )
    intent_reading: str = field(
        default=DEFAULT_INTENT_READING, kw_only=True, metadata={"help": INTENT_READING_HELP}
    )

    def __post_init__(self) -> None:
        one_of("value_reading", self.value_reading, VALUE_READINGS)
        one_of("intent_reading", self.intent_reading, INTENT_READINGS)

    def settings(self) -> ScoreSettings:
        """The score functions' settings these readings choose."""
        return ScoreSettings(value_reading=self.value_reading, intent_reading=self.intent_reading)


@dataclass(frozen=True)
class VerifierConfig(ScoreReadings):
    llm: str = field(
        default_factory=default_verifier,
        metadata={
            "help": "verifier backend: local:NAME | openai:URL#MODEL | gemini:MODEL (default "
            "offline: local:ups-verifier when its adapter ships, else local:smollm2)"
        },
    )
    score: str = field(
        default="bayesian_intent",
        metadata={"help": f"score function: {' | '.join(SCORE_FUNCTIONS)}"},
    )

    def __post_init__(self) -> None:
        try:
            parse_spec(self.llm)
        except ValueError as error:
            raise SettingError("llm", self.llm, str(error).split(": ", 1)[-1]) from None
        one_of("score", self.score, SCORE_FUNCTIONS)
        super().__post_init__()
