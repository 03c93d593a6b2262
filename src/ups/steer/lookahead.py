"""Which sample of the chosen option runs: the one whose imagined future serves the next phase.

Identical narrations are grouped, so an option usually holds several samples, and the paper
executes one of them drawn at random: they all achieve what the phase's narration says. But
they need not leave the same things possible afterwards: a grasp narrates the same whatever
pose it leaves the object in, and that pose can decide which placements can follow (measured
on the simulated task in the README, "Look-ahead").

With look-ahead, each sample of the chosen option is imagined on through the next phase
(``continuations`` futures of fresh policy samples from where it ended), the futures are
narrated and grouped into that phase's query under the instruction in force, and a judge gives
the options' probabilities: the verifier's (UPS), or, when a calibration episode is collected,
the annotator's (1 on the options achieving the user's intent). A sample is worth what its
futures are judged to offer (:class:`LookAheadValue`), and the best one runs (ties drawn at
random).

It only chooses *within* an option the prediction set already settled on, so the phase's
decision, and with it conformal prediction's guarantee for the phase, is untouched; the
calibration episodes are collected with the same choice (annotator's judge), so that they
come from the process they calibrate.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from ups.imagine.interleave import Proposals
from ups.imagine.options import query_from_narrations
from ups.imagine.protocols import ImaginedOutcome, Narrator
from ups.outcomes import TaskOutcomes
from ups.types import Query
from ups.verify.conversation import Usage
from ups.verify.errors import VerifyError

DEFAULT_CONTINUATIONS = 2
"""Futures imagined per sample by default (chosen on development scenarios with the mean value;
README, "Look-ahead")."""

Judge = Callable[[Query, Usage], Sequence[float]]
"""The probability of each option of a query (``"none"`` last), its cost added to the usage."""

Continuation = Callable[[Sequence[int], int, np.random.Generator], Proposals]
"""Imagines on from where some samples of a phase's proposals ended: one future of the given
number of steps per entry of the samples (:func:`~ups.imagine.interleave.continue_samples`
bound to the policy, world model and proposals; :func:`~ups.imagine.mixture.continue_mixed`
after learning)."""


class LookAheadValue(StrEnum):
    """What a sample's imagined futures are worth."""

    MEAN = "mean"
    """The mean probability of its futures' options: how likely one more sample from there
    serves the instruction (the default, chosen on development scenarios; README,
    "Look-ahead")."""
    REACH = "reach"
    """The judged probability of the distinct options its futures reach: the chance that the
    option the instruction wants is among them. The next phase proposes K samples of its own
    from where this one ends, so an outcome a future reaches even once is likely among its
    options, and a grasp that leaves both sides open serves an ambiguous request either way."""


@dataclass(frozen=True)
class LookAhead:
    """What look-ahead saw of the next phase, and what it chose."""

    phase: str
    """The phase imagined into."""
    samples: tuple[int, ...]
    """The chosen option's samples, in the option's order."""
    outcomes: tuple[tuple[str, ...], ...]
    """Per sample, the outcome keys of its imagined futures."""
    values: tuple[float, ...]
    """Per sample, what its futures are worth (:class:`LookAheadValue`; empty when the judge
    gave no probabilities)."""
    chosen: int
    usage: Usage = field(default_factory=Usage, hash=False)
    error: str = ""
    """Why the judge gave no probabilities, if it did not (a sample was then drawn at
    random)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase,
            "samples": list(self.samples),
            "outcomes": [list(o) for o in self.outcomes],
            "values": list(self.values),
            "chosen": self.chosen,
            "usage": self.usage.to_dict(),
            "error": self.error,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LookAhead:
        return cls(
            phase=data["phase"],
            samples=tuple(int(s) for s in data["samples"]),
            outcomes=tuple(tuple(o) for o in data["outcomes"]),
            values=tuple(float(v) for v in data["values"]),
            chosen=int(data["chosen"]),
            usage=Usage.from_dict(data.get("usage", {})),
            error=data.get("error", ""),
        )


def annotator_judge(outcomes: TaskOutcomes, phase: str, intent: str) -> Judge:
    """The annotator's judgement of a ``phase`` query: 1 on each option whose outcome achieves
    ``intent``, 0 elsewhere (``"none"`` included)."""

    def judge(query: Query, usage: Usage) -> Sequence[float]:
        return [
            float(
                not option.is_none
                and option.outcome is not None
                and outcomes.phase(phase).achieves(option.outcome, intent)
            )
            for option in query.options
        ]

    return judge


def look_ahead(
    continuation: Continuation,
    narrator: Narrator,
    samples: Sequence[int],
    *,
    phase: str,
    horizon: int,
    instruction: str,
    continuations: int,
    judge: Judge,
    rng: np.random.Generator,
    value: LookAheadValue = LookAheadValue.MEAN,
) -> LookAhead:
    """Choose among ``samples`` by their futures in ``phase`` imagined by ``continuation``
    (``horizon`` steps, ``continuations`` futures each)."""
    if continuations < 1:
        raise ValueError(f"continuations must be at least 1, got {continuations}")
    members = tuple(int(s) for s in samples)
    continued = [s for s in members for _ in range(continuations)]
    futures = continuation(continued, horizon, rng)
    narrations = [
        narrator.narrate(ImaginedOutcome(obs, act), phase)
        for obs, act in zip(futures.observations, futures.actions, strict=True)
    ]
    # row i: the futures of members[i], as the continuation returned them
    rows = np.arange(len(continued)).reshape(len(members), continuations)
    per_sample = tuple(tuple(narrations[i].key or "" for i in row) for row in rows)
    query = query_from_narrations(instruction, narrations, rng, phase=phase)
    usage = Usage()
    try:
        probs = list(judge(query, usage))
    except VerifyError as error:
        chosen = int(rng.choice(members))
        return LookAhead(phase, members, per_sample, (), chosen, usage, str(error))
    option_of = {s: o.index for o in query.options for s in o.samples}
    reached = [[option_of[int(i)] for i in row] for row in rows]
    if LookAheadValue(value) is LookAheadValue.MEAN:
        values = np.array([np.mean([probs[o] for o in row]) for row in reached])
    else:
        values = np.array([sum(probs[o] for o in set(row)) for row in reached])
    best = np.flatnonzero(values >= values.max() - 1e-12)
    chosen = members[int(rng.choice(best))]
    return LookAhead(phase, members, per_sample, tuple(float(v) for v in values), chosen, usage)
