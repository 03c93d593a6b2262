"""The shared vocabulary of every stage of the pipeline.

Everything here is an immutable value with a JSON form, so that a calibration run, a trace of a
steering execution or a benchmark result can be written to disk, shared and replayed without the
code that produced it. Validation happens at construction: a malformed query (no "none of the
above" option last, indices out of order, a true label that is not an option) is rejected where
it is made rather than surfacing later as a silently wrong coverage figure.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

NONE_OF_THE_ABOVE = "None of the above: no option achieves the task."
"""Text of the option that is appended to every query (the paper's K+1-th option)."""

OPTION_LETTERS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"


def option_letter(index: int) -> str:
    """Letter under which option ``index`` is shown to a language model (A, B, ...)."""
    if not 0 <= index < len(OPTION_LETTERS):
        raise ValueError(
            f"option index {index} has no letter: at most {len(OPTION_LETTERS)} options are "
            "supported per query; group identical narrations before building the query"
        )
    return OPTION_LETTERS[index]


class Category(StrEnum):
    """Why an episode is hard, as in the paper's Fig. 5-7.

    ``incapable`` is not a property of the instruction but of the policy's samples: a
    straightforward instruction whose intended mode no sample achieves.
    """

    STRAIGHTFORWARD = "straightforward"
    AMBIGUOUS = "ambiguous"
    INCAPABLE = "incapable"


class DecisionKind(StrEnum):
    """The three resolution strategies of uncertainty-aware steering."""

    EXECUTE = "execute"
    CLARIFY = "clarify"
    INTERVENE = "intervene"


@dataclass(frozen=True)
class Option:
    """One multiple-choice option: a narrated outcome, or "none of the above".

    ``samples`` lists which of the K policy proposals were narrated with this sentence (identical
    narrations are grouped into one option), so that choosing the option tells the robot which
    action plans it may execute. It is empty for "none of the above". ``outcome`` is the key of
    the narrated outcome in the task's outcome table (:mod:`ups.outcomes`), when the narrator
    reports one: labels, simulated users and evaluations reason with the key, never the text.
    """

    index: int
    text: str
    is_none: bool = False
    samples: tuple[int, ...] = ()
    outcome: str | None = None

    def __post_init__(self) -> None:
        if self.index < 0:
            raise ValueError(f"option index must be >= 0, got {self.index}")
        if not self.text.strip():
            raise ValueError(f"option {self.index} has an empty text")
        if self.is_none and (self.samples or self.outcome is not None):
            raise ValueError("the 'none of the above' option carries no samples and no outcome")
        object.__setattr__(self, "samples", tuple(int(s) for s in self.samples))

    @property
    def letter(self) -> str:
        return option_letter(self.index)

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "text": self.text,
            "is_none": self.is_none,
            "samples": list(self.samples),
            "outcome": self.outcome,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Option:
        outcome = data.get("outcome")
        return cls(
            index=int(data["index"]),
            text=str(data["text"]),
            is_none=bool(data.get("is_none", False)),
            samples=tuple(data.get("samples", ())),
            outcome=None if outcome is None else str(outcome),
        )


@dataclass(frozen=True)
class Query:
    """One verifier call: an instruction and the options it chooses among.

    Invariant: options are indexed 0..n-1 in order and the last one, only the last one, is
    "none of the above". ``observation`` is an opaque reference (a path, a frame id) to what the
    narrations were made from; ``phase`` names the stage of the task (e.g. "grasp", "place").
    """

    instruction: str
    options: tuple[Option, ...]
    phase: str | None = None
    observation: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", tuple(self.options))
        if not self.instruction.strip():
            raise ValueError("a query needs a non-empty instruction")
        if len(self.options) < 1:
            raise ValueError("a query needs at least the 'none of the above' option")
        for position, option in enumerate(self.options):
            if option.index != position:
                raise ValueError(
                    f"option at position {position} has index {option.index}: options must be "
                    "indexed 0..n-1 in order"
                )
        if not self.options[-1].is_none:
            raise ValueError("the last option of every query must be 'none of the above'")
        if any(option.is_none for option in self.options[:-1]):
            raise ValueError("only the last option may be 'none of the above'")
        option_letter(len(self.options) - 1)

    @classmethod
    def from_narrations(
        cls,
        instruction: str,
        narrations: Sequence[str],
        samples: Sequence[Sequence[int]] | None = None,
        *,
        outcomes: Sequence[str | None] | None = None,
        phase: str | None = None,
        observation: str | None = None,
        none_text: str = NONE_OF_THE_ABOVE,
    ) -> Query:
        """Build a query from distinct narrations (with their outcome keys, when known),
        appending "none of the above"."""
        groups = samples if samples is not None else [() for _ in narrations]
        keys = outcomes if outcomes is not None else [None for _ in narrations]
        if not len(groups) == len(keys) == len(narrations):
            raise ValueError(
                f"{len(narrations)} narrations but {len(groups)} sample groups and {len(keys)} "
                "outcome keys were given"
            )
        options = [
            Option(index=i, text=text, samples=tuple(group), outcome=key)
            for i, (text, group, key) in enumerate(zip(narrations, groups, keys, strict=True))
        ]
        options.append(Option(index=len(options), text=none_text, is_none=True))
        return cls(instruction, tuple(options), phase=phase, observation=observation)

    @property
    def n_options(self) -> int:
        return len(self.options)

    @property
    def none_index(self) -> int:
        return len(self.options) - 1

    def with_instruction(self, instruction: str) -> Query:
        """The same options under a rewritten instruction (after a clarification)."""
        return Query(instruction, self.options, phase=self.phase, observation=self.observation)

    def to_dict(self) -> dict[str, Any]:
        return {
            "instruction": self.instruction,
            "options": [option.to_dict() for option in self.options],
            "phase": self.phase,
            "observation": self.observation,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Query:
        return cls(
            instruction=str(data["instruction"]),
            options=tuple(Option.from_dict(o) for o in data["options"]),
            phase=data.get("phase"),
            observation=data.get("observation"),
        )


def _label_set(labels: Iterable[int], query: Query, position: int) -> frozenset[int]:
    result = frozenset(int(label) for label in labels)
    if not result:
        raise ValueError(
            f"query {position} has an empty true set: when no option is correct, the true set "
            "is {none of the above}"
        )
    bad = sorted(label for label in result if not 0 <= label < query.n_options)
    if bad:
        raise ValueError(
            f"query {position} has true labels {bad} outside its {query.n_options} options"
        )
    return result


@dataclass(frozen=True)
class Episode:
    """One task execution seen by the verifier: M queries with their true option sets.

    This is the unit of calibration: the sequence-level non-conformity score takes its maximum
    over the queries of an episode, which is what makes the guarantee hold although each query
    depends on the decisions before it.
    """

    queries: tuple[Query, ...]
    true_sets: tuple[frozenset[int], ...]
    category: Category
    episode_id: str = ""
    task: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        queries = tuple(self.queries)
        if not queries:
            raise ValueError("an episode needs at least one query")
        if len(self.true_sets) != len(queries):
            raise ValueError(
                f"episode has {len(queries)} queries but {len(self.true_sets)} true sets"
            )
        true_sets = tuple(
            _label_set(labels, query, i)
            for i, (labels, query) in enumerate(zip(self.true_sets, queries, strict=True))
        )
        object.__setattr__(self, "queries", queries)
        object.__setattr__(self, "true_sets", true_sets)
        object.__setattr__(self, "category", Category(self.category))
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_queries(self) -> int:
        return len(self.queries)

    def to_dict(self) -> dict[str, Any]:
        return {
            "episode_id": self.episode_id,
            "task": self.task,
            "category": self.category.value,
            "queries": [query.to_dict() for query in self.queries],
            "true_sets": [sorted(s) for s in self.true_sets],
            "metadata": dict(self.metadata),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Episode:
        return cls(
            queries=tuple(Query.from_dict(q) for q in data["queries"]),
            true_sets=tuple(frozenset(s) for s in data["true_sets"]),
            category=Category(data["category"]),
            episode_id=str(data.get("episode_id", "")),
            task=str(data.get("task", "")),
            metadata=dict(data.get("metadata", {})),
        )


def _probability_vector(values: Sequence[float], query: Query, position: int) -> tuple[float, ...]:
    probs = tuple(float(v) for v in values)
    if len(probs) != query.n_options:
        raise ValueError(
            f"query {position} has {query.n_options} options but {len(probs)} probabilities"
        )
    if any(not 0.0 <= p <= 1.0 for p in probs):
        raise ValueError(f"query {position} has probabilities outside [0, 1]: {probs}")
    return probs


@dataclass(frozen=True)
class ScoredEpisode:
    """An episode together with the verifier's probabilities for each of its queries.

    ``usage`` records what producing the scores cost (calls, tokens), so benchmark reports can
    show the price of each score function next to its quality.
    """

    episode: Episode
    probs: tuple[tuple[float, ...], ...]
    scorer: str = ""
    usage: Mapping[str, float] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if len(self.probs) != self.episode.n_queries:
            raise ValueError(
                f"episode has {self.episode.n_queries} queries but {len(self.probs)} "
                "probability vectors were given"
            )
        probs = tuple(
            _probability_vector(p, q, i)
            for i, (p, q) in enumerate(zip(self.probs, self.episode.queries, strict=True))
        )
        object.__setattr__(self, "probs", probs)
        object.__setattr__(self, "usage", dict(self.usage))

    @property
    def category(self) -> Category:
        return self.episode.category

    def to_dict(self) -> dict[str, Any]:
        return {
            "episode": self.episode.to_dict(),
            "probs": [list(p) for p in self.probs],
            "scorer": self.scorer,
            "usage": dict(self.usage),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ScoredEpisode:
        return cls(
            episode=Episode.from_dict(data["episode"]),
            probs=tuple(tuple(p) for p in data["probs"]),
            scorer=str(data.get("scorer", "")),
            usage=dict(data.get("usage", {})),
        )


@dataclass(frozen=True)
class PredictionSet:
    """The options a predictor keeps for one query; the last index is "none of the above"."""

    members: frozenset[int]
    n_options: int

    def __post_init__(self) -> None:
        members = frozenset(int(m) for m in self.members)
        if self.n_options < 1:
            raise ValueError("a prediction set is over at least one option")
        bad = sorted(m for m in members if not 0 <= m < self.n_options)
        if bad:
            raise ValueError(f"prediction set members {bad} outside {self.n_options} options")
        object.__setattr__(self, "members", members)

    @property
    def none_index(self) -> int:
        return self.n_options - 1

    @property
    def size(self) -> int:
        return len(self.members)

    @property
    def is_empty(self) -> bool:
        return not self.members

    @property
    def contains_none(self) -> bool:
        return self.none_index in self.members

    @property
    def only_none(self) -> bool:
        return self.members == {self.none_index}

    def covers(self, true_set: Iterable[int]) -> bool:
        """Whether every true option is in the set (the guarantee of the paper's Theorem 1)."""
        return frozenset(true_set) <= self.members

    def to_dict(self) -> dict[str, Any]:
        return {"members": sorted(self.members), "n_options": self.n_options}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PredictionSet:
        return cls(members=frozenset(data["members"]), n_options=int(data["n_options"]))


@dataclass(frozen=True)
class Decision:
    """What the steering system does with one prediction set.

    - execute ``option``: the set is a single real option;
    - clarify among ``candidates``: the set has several members (possibly including "none");
    - intervene: the set is exactly {none}, or empty (``empty`` is then true, so metrics can
      count empty sets separately from a verifier that positively rejected every sample).
    """

    kind: DecisionKind
    option: int | None = None
    candidates: frozenset[int] = frozenset()
    empty: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", DecisionKind(self.kind))
        object.__setattr__(self, "candidates", frozenset(int(c) for c in self.candidates))
        if self.kind is DecisionKind.EXECUTE and self.option is None:
            raise ValueError("an execute decision needs the option to execute")
        if self.kind is not DecisionKind.EXECUTE and self.option is not None:
            raise ValueError(f"a {self.kind.value} decision does not execute an option")
        if self.kind is DecisionKind.CLARIFY and len(self.candidates) < 2:
            raise ValueError("a clarify decision needs at least two candidate options")
        if self.empty and self.kind is not DecisionKind.INTERVENE:
            raise ValueError("an empty prediction set can only lead to an intervention")

    @classmethod
    def from_set(cls, prediction: PredictionSet) -> Decision:
        """The paper's resolution rule (Section IV-C) applied to a prediction set."""
        if prediction.is_empty:
            return cls(DecisionKind.INTERVENE, empty=True)
        if prediction.only_none:
            return cls(DecisionKind.INTERVENE, candidates=prediction.members)
        if prediction.size == 1:
            (option,) = prediction.members
            return cls(DecisionKind.EXECUTE, option=option, candidates=prediction.members)
        return cls(DecisionKind.CLARIFY, candidates=prediction.members)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind.value,
            "option": self.option,
            "candidates": sorted(self.candidates),
            "empty": self.empty,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Decision:
        option = data.get("option")
        return cls(
            kind=DecisionKind(data["kind"]),
            option=None if option is None else int(option),
            candidates=frozenset(data.get("candidates", ())),
            empty=bool(data.get("empty", False)),
        )


def to_json(value: Option | Query | Episode | ScoredEpisode | PredictionSet | Decision) -> str:
    """One-line JSON of any vocabulary value (the form used in JSONL result files)."""
    return json.dumps(value.to_dict(), sort_keys=True)
