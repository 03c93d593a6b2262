"""Episode scorers: what the benchmarks run to turn labelled episodes into scored ones.

Two kinds exist: the language-model verifier of :mod:`ups.verify` (``llm:<backend spec>`` with
a score function), which sees only the instruction and the options, and the verifier noise model
(``noise-model``), a test device that reads the labels. A query the language model cannot score
(it kept replying unusably) makes the whole episode unscorable: the benchmark records it as such
and never substitutes a made-up distribution.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ups.bench.verifier_noise import NOISE_MODEL, VerifierNoiseModel
from ups.types import Episode, ScoredEpisode

if TYPE_CHECKING:
    from ups.verify.scores import ScoreFunction, ScoreSettings

LLM_PREFIX = "llm:"


class UnscorableEpisodeError(RuntimeError):
    """The verifier could not produce probabilities for some query of an episode."""

    def __init__(self, episode_id: str, reason: str) -> None:
        super().__init__(f"episode {episode_id} could not be scored: {reason}")
        self.episode_id = episode_id
        self.reason = reason


class EpisodeScorer(Protocol):
    """Scores every query of an episode; ``config`` goes into the run manifest."""

    @property
    def name(self) -> str: ...

    def config(self) -> dict[str, Any]: ...

    def score(self, episode: Episode) -> ScoredEpisode: ...


class LanguageModelScorer:
    """The real verifier: a score function of :mod:`ups.verify` applied query by query.

    One score function serves the whole run, so per-instruction work (the Bayesian intents) is
    done once and reused across phases and episodes.
    """

    def __init__(self, function: ScoreFunction, llm: str) -> None:
        self.llm = llm
        self._function = function

    @classmethod
    def from_spec(
        cls,
        llm: str,
        score: str,
        *,
        cache_path: Path | None = None,
        cache_mode: str = "rw",
        settings: ScoreSettings | None = None,
    ) -> LanguageModelScorer:
        from ups.verify.scores import build_score_function

        function = build_score_function(
            score, llm, cache_path=cache_path, cache_mode=cache_mode, settings=settings
        )
        return cls(function, llm)

    @property
    def name(self) -> str:
        return f"{self._function.name} ({self.llm})"

    def config(self) -> dict[str, Any]:
        config: dict[str, Any] = {"llm": self.llm, "score": self._function.name}
        settings = getattr(self._function, "settings", None)
        if settings is not None:
            config["value_reading"] = settings.value_reading
            if self._function.name == "bayesian_intent":
                config["intent_reading"] = settings.intent_reading
        return config

    def score(self, episode: Episode) -> ScoredEpisode:
        from ups.verify.conversation import Usage
        from ups.verify.errors import VerifyError

        probs: list[tuple[float, ...]] = []
        usage = Usage()
        for query in episode.queries:
            try:
                result = self._function.score(query)
            except VerifyError as error:
                raise UnscorableEpisodeError(episode.episode_id, str(error)) from error
            probs.append(result.probs)
            usage.add(result.usage)
        cost = {k: float(v) for k, v in usage.to_dict().items() if k != "cache_hits"}
        return ScoredEpisode(episode, tuple(probs), scorer=self.name, usage=cost)


def build_episode_scorer(
    spec: str,
    *,
    score: str = "bayesian_intent",
    cache_path: Path | None = None,
    cache_mode: str = "rw",
    settings: ScoreSettings | None = None,
) -> EpisodeScorer:
    """The scorer named by a ``--verifier`` spec (``score`` and ``settings`` apply to ``llm:``
    specs only; ``settings`` defaults to :class:`~ups.verify.scores.ScoreSettings`')."""
    if spec.startswith(LLM_PREFIX):
        return LanguageModelScorer.from_spec(
            spec.removeprefix(LLM_PREFIX),
            score,
            cache_path=cache_path,
            cache_mode=cache_mode,
            settings=settings,
        )
    if spec.split(":", 1)[0] == NOISE_MODEL:
        return VerifierNoiseModel.from_spec(spec)
    raise ValueError(
        f"unknown verifier '{spec}': use 'llm:<backend>' (e.g. llm:local:smollm2, "
        f"llm:openai:http://localhost:8000/v1#model, llm:gemini:gemini-2.0-flash) or "
        f"'{NOISE_MODEL}[:key=value,...]' (the verifier noise model for testing calibration)"
    )
