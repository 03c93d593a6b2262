"""How faithful a world model's imagination is: imagined outcomes against real ones.

The verifier only ever reads narrations of *imagined* futures, and the conformal guarantee
assumes they are faithful. Fidelity is therefore measured where it matters, on the narration:
does the narrator say the same about the imagined and the real outcome of the same plan?

Two measurements, both per phase, share one aggregation (:func:`score`):

- replay: held-out real trajectories, their recorded actions imagined open loop from the real
  observations at the phase start (:func:`replay_comparisons`);
- proposals: plans generated with the interleaved policy + world-model loop, executed as the
  robot would execute them in a reference world (the simulator,
  :func:`ups.imagine.interleave.realise`), each imagined outcome against its real one
  (:func:`proposal_comparisons`). This is what steering relies on. Each start is independent
  (its own seed), so the replays run on several workers (:mod:`ups.parallel`) with the results
  of one.

Where a phase starts and how far imagined and real states are apart (in the task's own terms)
is the task's business: it passes phase windows and an error function.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.interleave import propose, realise
from ups.imagine.protocols import ImaginedOutcome, Narrator, Observation, Policy, WorldModel
from ups.parallel import SEQUENTIAL, Parallelism, run_in_order
from ups.policies.dataset import Trajectory

PhaseWindows = Callable[[npt.NDArray[np.floating[Any]]], Mapping[str, tuple[int, int]]]
"""A real trajectory's observations ``(T, D)`` -> ``phase -> (first step, end step)``."""
FinalErrors = Callable[
    [npt.NDArray[np.floating[Any]], npt.NDArray[np.floating[Any]]], Mapping[str, float]
]
"""Imagined and real final observations -> named errors (e.g. object position in metres)."""


@dataclass
class NarrationAgreement:
    """How often imagined and real outcomes were narrated alike, with the confusions."""

    compared: int = 0
    agreed: int = 0
    confusion: dict[str, int] = field(default_factory=dict)
    """Counts of ``"real -> imagined"`` outcome-key pairs."""

    @property
    def agreement(self) -> float:
        return self.agreed / self.compared if self.compared else float("nan")

    def add(self, real: str, imagined: str) -> None:
        self.compared += 1
        self.agreed += int(real == imagined)
        pair = f"{real} -> {imagined}"
        self.confusion[pair] = self.confusion.get(pair, 0) + 1

    def to_dict(self) -> dict[str, Any]:
        return {
            "compared": self.compared,
            "agreement": self.agreement,
            "confusion": dict(sorted(self.confusion.items())),
        }


def agreement_by_phase(pairs: Iterable[tuple[str, str, str]]) -> dict[str, NarrationAgreement]:
    """``(phase, real key, imagined key)`` triples, aggregated per phase in order of appearance."""
    result: dict[str, NarrationAgreement] = {}
    for phase, real, imagined in pairs:
        result.setdefault(phase, NarrationAgreement()).add(real, imagined)
    return result


@dataclass(frozen=True)
class Comparison:
    """One imagined outcome next to its real counterpart."""

    phase: str
    imagined: npt.NDArray[np.floating[Any]]
    """Imagined observations of the phase, ``(T, D)``."""
    real: npt.NDArray[np.floating[Any]]
    actions: npt.NDArray[np.floating[Any]]


@dataclass(frozen=True)
class PhaseFidelity:
    phase: str
    narration: NarrationAgreement
    errors: Mapping[str, float] = field(default_factory=dict)
    """Mean of each of the task's final-state errors over the cases."""

    @property
    def cases(self) -> int:
        return self.narration.compared

    def to_dict(self) -> dict[str, Any]:
        return {"phase": self.phase, **self.narration.to_dict(), "errors": dict(self.errors)}


def narrated_key(
    narrator: Narrator,
    observations: npt.NDArray[np.floating[Any]],
    actions: npt.NDArray[np.floating[Any]],
    phase: str,
) -> str:
    """The outcome key the narrator gives an outcome; comparing outcomes needs keys."""
    narration = narrator.narrate(ImaginedOutcome(observations=observations, actions=actions), phase)
    if narration.key is None:
        raise ValueError("fidelity compares outcome keys: the narrator must report them")
    return narration.key


def score(
    comparisons: Iterable[Comparison], narrator: Narrator, errors: FinalErrors | None = None
) -> list[PhaseFidelity]:
    """Aggregate comparisons per phase: narration agreement and the mean final errors."""
    by_phase: dict[str, list[Comparison]] = {}
    for comparison in comparisons:
        by_phase.setdefault(comparison.phase, []).append(comparison)
    results = []
    for phase, cases in by_phase.items():
        agreement = NarrationAgreement()
        measured: dict[str, list[float]] = {}
        for case in cases:
            agreement.add(
                narrated_key(narrator, case.real, case.actions, phase),
                narrated_key(narrator, case.imagined, case.actions, phase),
            )
            for name, value in (errors(case.imagined[-1], case.real[-1]) if errors else {}).items():
                measured.setdefault(name, []).append(float(value))
        means = {name: float(np.mean(values)) for name, values in measured.items()}
        results.append(PhaseFidelity(phase, agreement, means))
    return results


def replay_comparisons(
    world_model: WorldModel[Any],
    trajectories: Sequence[Trajectory],
    windows: PhaseWindows,
    generator: np.random.Generator,
) -> list[Comparison]:
    """Open-loop imagination of each held-out trajectory's recorded actions, phase by phase.

    The imagination starts from the two real observations before the phase's first action
    (the first one repeated at the start of an episode, as a fresh history is padded).
    """
    comparisons = []
    for trajectory in trajectories:
        obs, actions = trajectory.observations, trajectory.actions
        for phase, (start, end) in windows(obs).items():
            history = [Observation(obs[max(start - 1, 0)]), Observation(obs[start])]
            state = world_model.start(history, 1)
            plan = actions[start:end]
            _, imagined = world_model.imagine(state, plan[None], generator)
            comparisons.append(Comparison(phase, imagined[0], obs[start + 1 : end + 1], plan))
    return comparisons


ProposalStart = tuple[str, list[Observation], int]
"""``(phase, real history, seed)``: where one start's proposals begin, and their seed."""


@dataclass(frozen=True)
class ProposalReplay:
    """K interleaved proposals from a start, each executed in the reference world, as a
    :class:`~ups.parallel.Job`: each worker makes its reference world (a simulator) once."""

    policy: Policy
    world_model: WorldModel[Any]
    make_reference: Callable[[], WorldModel[Any]]
    k: int
    horizons: Mapping[str, int]

    def start(self) -> Callable[[ProposalStart], list[Comparison]]:
        reference = self.make_reference()

        def replay(start: ProposalStart) -> list[Comparison]:
            phase, history, seed = start
            generator = np.random.default_rng(seed)
            proposals = propose(
                self.policy, self.world_model, history, self.k, self.horizons[phase], generator
            )
            real = realise(self.policy, reference, history, proposals, generator)
            return [
                Comparison(phase, proposals.observations[i], real[i], proposals.actions[i])
                for i in range(self.k)
            ]

        return replay


def proposal_comparisons(
    policy: Policy,
    world_model: WorldModel[Any],
    make_reference: Callable[[], WorldModel[Any]],
    start_histories: Sequence[tuple[str, list[Observation]]],
    k: int,
    horizons: Mapping[str, int],
    generator: np.random.Generator,
    parallelism: Parallelism = SEQUENTIAL,
) -> list[Comparison]:
    """Interleaved proposals from each ``(phase, real history)``, executed in the world
    ``make_reference`` makes (one per worker), in the order of the starts.

    Every start's seed is drawn from ``generator`` before any start runs, so the comparisons
    are the same whatever the number of workers in ``parallelism``.
    """
    seeds = generator.integers(2**63, size=len(start_histories))
    starts = [
        (phase, history, int(seed))
        for (phase, history), seed in zip(start_histories, seeds, strict=True)
    ]
    job = ProposalReplay(policy, world_model, make_reference, k, horizons)
    return [c for replayed in run_in_order(job, starts, parallelism) for c in replayed]
