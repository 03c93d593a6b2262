"""What a task's phases can end in, and which user intents each ending achieves.

Every task declares, per phase (one verifier call each), the outcomes its narrator can report:
a stable key (``"left"``, ``"drop"``), the sentence the verifier reads, and the intents the
outcome fulfils. The key is what the rest of the pipeline reasons with: the annotator labels
true option sets from it, the simulated user recognises what it wants by it, and the closed-loop
evaluation judges real outcomes by it. Sentences are for language models and people; nothing
recovers an outcome by matching its text.

The annotator's rule lives here because it is the definition of the ground truth every dataset
of the project is labelled with: for each plausible intent of the instruction, the options whose
outcome achieves it, or "none of the above" when no option does.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

from ups.types import Episode, Option, Query, ScoredEpisode

ANY_INTENT: frozenset[str] = frozenset({"*"})
"""Marker for a mode-neutral success (a grasp): it achieves whatever the user intends."""


@dataclass(frozen=True)
class Outcome:
    """One narratable outcome of a phase."""

    key: str
    text: str
    achieves: frozenset[str]
    """Intents this outcome satisfies; :data:`ANY_INTENT` for all, empty for a failure."""

    def achieves_intent(self, intent: str) -> bool:
        return self.achieves == ANY_INTENT or intent in self.achieves

    @property
    def is_failure(self) -> bool:
        return not self.achieves


@dataclass(frozen=True)
class PhaseOutcomes:
    """The outcomes one verifier call chooses among."""

    phase: str
    outcomes: tuple[Outcome, ...]

    def __post_init__(self) -> None:
        keys = [o.key for o in self.outcomes]
        texts = [o.text for o in self.outcomes]
        if not keys:
            raise ValueError(f"phase '{self.phase}' has no outcomes")
        if len(set(keys)) != len(keys) or len(set(texts)) != len(texts):
            raise ValueError(f"phase '{self.phase}' repeats an outcome key or sentence: {keys}")

    def outcome(self, key: str) -> Outcome:
        for outcome in self.outcomes:
            if outcome.key == key:
                return outcome
        known = ", ".join(o.key for o in self.outcomes)
        raise KeyError(f"phase '{self.phase}' has no outcome '{key}' (known: {known})")

    def achieves(self, key: str, intent: str) -> bool:
        """Whether outcome ``key`` of this phase fulfils ``intent``."""
        return self.outcome(key).achieves_intent(intent)

    def query(self, instruction: str, shown: Sequence[Outcome] | None = None) -> Query:
        """The query whose options narrate ``shown`` (default: every outcome, in table
        order), each keyed by its outcome so the annotator's rule can label it."""
        chosen = self.outcomes if shown is None else shown
        return Query.from_narrations(
            instruction,
            [o.text for o in chosen],
            outcomes=[o.key for o in chosen],
            phase=self.phase,
        )


@dataclass(frozen=True)
class TaskOutcomes:
    """All phases of a task, in execution order."""

    phases: tuple[PhaseOutcomes, ...]

    def __post_init__(self) -> None:
        names = [p.phase for p in self.phases]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"a task needs distinct phases, got {names}")
        # A key names one kind of outcome across the task, so that an option's key alone says
        # what it achieves (a "miss" of the grasp and of the insertion both fail).
        meaning: dict[str, frozenset[str]] = {}
        for phase in self.phases:
            for outcome in phase.outcomes:
                if meaning.setdefault(outcome.key, outcome.achieves) != outcome.achieves:
                    raise ValueError(
                        f"outcome key '{outcome.key}' achieves different intents in different "
                        "phases; give the outcomes distinct keys"
                    )

    def __iter__(self) -> Iterator[PhaseOutcomes]:
        return iter(self.phases)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.phase for p in self.phases)

    def phase(self, name: str) -> PhaseOutcomes:
        for phase in self.phases:
            if phase.phase == name:
                return phase
        raise KeyError(f"no phase '{name}' (phases: {', '.join(self.names)})")

    @property
    def intents(self) -> tuple[str, ...]:
        """Every intent some outcome achieves, sorted."""
        found = {i for p in self.phases for o in p.outcomes for i in o.achieves}
        return tuple(sorted(found - ANY_INTENT))

    def final_outcome(self, intent: str) -> Outcome:
        """The outcome of the last phase that fulfils ``intent``: what the user wants to see."""
        for phase in reversed(self.phases):
            for outcome in phase.outcomes:
                if intent in outcome.achieves:
                    return outcome
        raise KeyError(f"no outcome achieves intent '{intent}' (intents: {self.intents})")

    def achieves(self, key: str, intent: str) -> bool:
        """Whether outcome ``key`` (of any phase: keys mean the same everywhere) fulfils
        ``intent``."""
        for phase in self.phases:
            if any(o.key == key for o in phase.outcomes):
                return phase.achieves(key, intent)
        raise KeyError(f"no phase has an outcome '{key}'")

    def check_intent(self, intent: str) -> str:
        if intent not in self.intents:
            raise ValueError(
                f"'{intent}' is not an intent of this task (its intents: {', '.join(self.intents)})"
            )
        return intent


def _option_key(option: Option) -> str:
    if option.outcome is None:
        raise ValueError(
            f"option {option.letter} ('{option.text}') carries no outcome key: label queries "
            "built from a narrator that reports its outcome keys"
        )
    return option.outcome


def _phase_of(query: Query, outcomes: TaskOutcomes) -> PhaseOutcomes:
    if query.phase is None:
        raise ValueError("the annotator needs to know the phase of the query (Query.phase)")
    return outcomes.phase(query.phase)


def achieving_options(query: Query, outcomes: TaskOutcomes, intent: str) -> list[int]:
    """Indices of the real options whose outcome fulfils ``intent``, in option order."""
    phase = _phase_of(query, outcomes)
    return [o.index for o in query.options[:-1] if phase.achieves(_option_key(o), intent)]


def true_option_set(query: Query, outcomes: TaskOutcomes, intents: Sequence[str]) -> frozenset[int]:
    """Per plausible intent its achieving options, else "none"; the union over intents."""
    if not intents:
        raise ValueError("the true set needs at least one plausible intent")
    labels: set[int] = set()
    for intent in intents:
        labels |= set(achieving_options(query, outcomes, intent)) or {query.none_index}
    return frozenset(labels)


def correct_option(query: Query, outcomes: TaskOutcomes, intent: str) -> int | None:
    """The first option whose outcome fulfils ``intent``, if any."""
    achieving = achieving_options(query, outcomes, intent)
    return achieving[0] if achieving else None


def realised_option_set(
    query: Query, sample_outcomes: Sequence[str], outcomes: TaskOutcomes, intents: Sequence[str]
) -> frozenset[int]:
    """The annotator's rule applied to what the options' samples really did.

    The options stay the imagined ones (they are what the verifier scored); only their truth is
    judged by the real outcome of each sample. An option achieves an intent when at least half
    of its samples really did: executing an option runs one of its samples at random, so it
    then succeeds at least as often as not. This is the ground truth that coverage "against
    real outcomes" is measured with.
    """
    if not intents:
        raise ValueError("the true set needs at least one plausible intent")
    n_samples = 1 + max((s for o in query.options for s in o.samples), default=-1)
    if len(sample_outcomes) != n_samples:
        raise ValueError(
            f"the query's options hold {n_samples} samples but {len(sample_outcomes)} real "
            "outcomes were given: pass one real outcome key per sample"
        )
    empty = [o.letter for o in query.options[:-1] if not o.samples]
    if empty:
        raise ValueError(
            f"options {', '.join(empty)} have no samples: real truth is judged by the samples "
            "an option groups (build the query with its sample groups)"
        )
    phase = _phase_of(query, outcomes)
    labels: set[int] = set()
    for intent in intents:
        achieving = {
            option.index
            for option in query.options[:-1]
            if 2 * sum(phase.achieves(sample_outcomes[s], intent) for s in option.samples)
            >= len(option.samples)
        }
        labels |= achieving or {query.none_index}
    return frozenset(labels)


def realised_episode(episode: Episode, outcomes: TaskOutcomes) -> Episode:
    """``episode`` with its true sets judged by real outcomes (:func:`realised_option_set`).

    Needs the real outcome of every sample, which an oracle records when it replays them
    (``metadata["sample_outcomes"]``). The category is kept as collected, so that metrics per
    category compare the same episodes under both ground truths.
    """
    real = episode.metadata.get("sample_outcomes")
    intents = episode.metadata.get("plausible_intents")
    if not real or any(keys is None for keys in real) or not intents:
        raise ValueError(
            f"episode '{episode.episode_id}' has no real outcome for its samples: collect it "
            "with an oracle (`ups bench sim` without --no-oracle)"
        )
    true_sets = tuple(
        realised_option_set(query, keys, outcomes, intents)
        for query, keys in zip(episode.queries, real, strict=True)
    )
    return replace(episode, true_sets=true_sets)


def realised_scores(
    episodes: Sequence[ScoredEpisode], outcomes: TaskOutcomes
) -> list[ScoredEpisode]:
    """The same scores, with every episode's true sets judged by real outcomes."""
    return [replace(s, episode=realised_episode(s.episode, outcomes)) for s in episodes]
