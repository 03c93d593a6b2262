"""How faithful the latent world model's imagination is on the square-nut task.

Two measurements, both per phase (grasp, place):

- replay: for held-out real trajectories, imagine the recorded actions open loop from the real
  observations at the phase start and compare the imagined end of the phase with the real one;
- proposals: generate K plans with the interleaved policy + latent world model loop, execute the
  same plans in the simulator as the robot would (:func:`ups.imagine.interleave.realise`), and
  compare the imagined outcome of each plan with its real one.
  This is what steering relies on: the verifier judges the narration of an imagined outcome.

Each comparison reports the error of the final nut position and yaw and whether the narrator
says the same sentence about the imagined and the real outcome.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ups.imagine.interleave import propose, realise
from ups.imagine.protocols import ImaginedOutcome, Narrator, Observation, Policy, WorldModel
from ups.policies.dataset import Trajectory
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS, first_grasp_boundary, nut_yaw


@dataclass(frozen=True)
class Comparison:
    """One imagined outcome next to its real counterpart."""

    phase: str
    imagined: np.ndarray
    """Imagined observations of the phase, (T, D)."""
    real: np.ndarray
    actions: np.ndarray


@dataclass(frozen=True)
class PhaseFidelity:
    phase: str
    cases: int
    nut_position_error: float
    """Mean distance between imagined and real final nut positions, in metres."""
    nut_yaw_error_deg: float
    """Mean absolute difference of the final nut yaws, in degrees."""
    narration_agreement: float
    """Share of cases whose imagined narration equals the real one."""
    confusion: dict[str, int] = field(default_factory=dict)
    """Counts of ``"real -> imagined"`` narration pairs (outcome keys)."""


def _key(narrator: Narrator, observations: np.ndarray, actions: np.ndarray, phase: str) -> str:
    return narrator.narrate(ImaginedOutcome(observations=observations, actions=actions), phase)


def score(
    comparisons: Iterable[Comparison], narrator: Narrator, short: dict[str, str] | None = None
) -> list[PhaseFidelity]:
    """Aggregate comparisons per phase (``short`` maps sentences to short labels)."""
    by_phase: dict[str, list[Comparison]] = {}
    for comparison in comparisons:
        by_phase.setdefault(comparison.phase, []).append(comparison)
    results = []
    for phase, cases in by_phase.items():
        position, yaw, agree = [], [], []
        confusion: Counter[str] = Counter()
        for case in cases:
            imagined_end, real_end = case.imagined[-1], case.real[-1]
            position.append(
                float(
                    np.linalg.norm(
                        obs_field(imagined_end, "nut_pos") - obs_field(real_end, "nut_pos")
                    )
                )
            )
            difference = float(nut_yaw(imagined_end) - nut_yaw(real_end))
            yaw.append(abs(np.degrees(np.arctan2(np.sin(difference), np.cos(difference)))))
            said = _key(narrator, case.imagined, case.actions, phase)
            true = _key(narrator, case.real, case.actions, phase)
            agree.append(said == true)
            labels = short or {}
            confusion[f"{labels.get(true, true)} -> {labels.get(said, said)}"] += 1
        results.append(
            PhaseFidelity(
                phase=phase,
                cases=len(cases),
                nut_position_error=float(np.mean(position)),
                nut_yaw_error_deg=float(np.mean(yaw)),
                narration_agreement=float(np.mean(agree)),
                confusion=dict(confusion),
            )
        )
    return results


def phase_windows(
    observations: np.ndarray, horizons: dict[str, int] | None = None
) -> dict[str, tuple[int, int]]:
    """``phase -> (first step, end step)`` of a real trajectory, cut to its length.

    The grasp phase starts at step 0, the place phase where the nut is first held and lifted
    (:func:`first_grasp_boundary`); a trajectory that never lifts the nut has no place phase.
    """
    horizons = horizons or PHASE_HORIZONS
    last = len(observations) - 1
    windows = {"grasp": (0, min(horizons["grasp"], last))}
    boundary = first_grasp_boundary(observations)
    if boundary is not None and boundary < last:
        windows["place"] = (boundary, min(boundary + horizons["place"], last))
    return windows


def replay_comparisons(
    world_model: WorldModel,
    trajectories: Sequence[Trajectory],
    generator: np.random.Generator,
    horizons: dict[str, int] | None = None,
) -> list[Comparison]:
    """Open-loop imagination of each held-out trajectory's recorded actions, phase by phase."""
    comparisons = []
    for trajectory in trajectories:
        obs, actions = trajectory.observations, trajectory.actions
        for phase, (start, end) in phase_windows(obs, horizons).items():
            history = [Observation(obs[max(start - 1, 0)]), Observation(obs[start])]
            state = world_model.start(history, 1)
            plan = actions[start:end]
            _, imagined = world_model.imagine(state, plan[None], generator)
            comparisons.append(Comparison(phase, imagined[0], obs[start + 1 : end + 1], plan))
    return comparisons


def proposal_comparisons(
    policy: Policy,
    world_model: WorldModel,
    simulator: WorldModel,
    start_histories: Sequence[tuple[str, list[Observation]]],
    k: int,
    generator: np.random.Generator,
    horizons: dict[str, int] | None = None,
) -> list[Comparison]:
    """Interleaved proposals from each ``(phase, real history)``, executed in the simulator."""
    horizons = horizons or PHASE_HORIZONS
    comparisons = []
    for phase, history in start_histories:
        proposals = propose(policy, world_model, history, k, horizons[phase], generator)
        real = realise(policy, simulator, history, proposals, generator)
        for sample in range(k):
            comparisons.append(
                Comparison(
                    phase, proposals.observations[sample], real[sample], proposals.actions[sample]
                )
            )
    return comparisons
