"""How faithful a world model is on the square-nut task (``ups task nut-square fidelity``).

The measurement itself is generic (:mod:`ups.world_models.fidelity`); this module says what it
means here: where the phases of a real trajectory begin and end (the grasp phase from step 0,
the place phase from the first step the nut is held and lifted), and how far an imagined final
state is from the real one (the nut's position in metres and its yaw in degrees).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation, Policy, WorldModel
from ups.parallel import SEQUENTIAL, Parallelism
from ups.policies.dataset import Trajectory, load_trajectories
from ups.tasks.base import FidelityMeasure
from ups.tasks.nut_square.layout import OBS_LAYOUT, obs_field
from ups.tasks.nut_square.narrator import NutSquareNarrator
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS, first_grasp_boundary, nut_yaw
from ups.world_models.fidelity import proposal_comparisons, replay_comparisons, score


def phase_windows(
    observations: npt.NDArray[np.floating[Any]], horizons: Mapping[str, int] | None = None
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


def final_errors(
    imagined: npt.NDArray[np.floating[Any]], real: npt.NDArray[np.floating[Any]]
) -> dict[str, float]:
    """Distance of the final nut positions (m) and difference of their yaws (degrees)."""
    position = np.linalg.norm(obs_field(imagined, "nut_pos") - obs_field(real, "nut_pos"))
    difference = float(nut_yaw(imagined) - nut_yaw(real))
    yaw = abs(np.degrees(np.arctan2(np.sin(difference), np.cos(difference))))
    return {"nut_position_m": float(position), "nut_yaw_deg": float(yaw)}


def phase_start_histories(
    trajectories: Sequence[Trajectory],
) -> list[tuple[str, list[Observation]]]:
    """``(phase, history)`` at every phase start of real trajectories loaded with their states:
    the two real observations before the phase's first action, each with its simulator state,
    so that proposals from there can be executed in the simulator."""
    histories = []
    for trajectory in trajectories:
        if trajectory.states is None:
            raise ValueError(f"{trajectory.name} has no simulator states: load with with_states")
        for phase, (start, _) in phase_windows(trajectory.observations).items():
            history = [
                Observation(trajectory.observations[i], sim_state=trajectory.states[i])
                for i in (max(start - 1, 0), start)
            ]
            histories.append((phase, history))
    return histories


def measure_fidelity(
    world_model: WorldModel[Any],
    policy: Policy,
    make_reference: Callable[[], WorldModel[Any]],
    held_out: Path,
    starts: int,
    k: int,
    seed: int,
    names: tuple[str, str] = ("", ""),
    parallelism: Parallelism = SEQUENTIAL,
) -> FidelityMeasure:
    """Imagined vs real outcomes on held-out trajectories, per phase.

    Replay: every held-out trajectory's recorded actions. Proposals: ``k`` interleaved plans
    from each phase start of the first ``starts`` trajectories, executed in the world
    ``make_reference`` makes (the simulator), the starts on the workers of ``parallelism``.
    ``names`` (world model, policy) go into the result.
    """
    trajectories = load_trajectories(held_out, OBS_LAYOUT, with_states=True)
    narrator = NutSquareNarrator()
    generator = np.random.default_rng(seed)
    replay = score(
        replay_comparisons(world_model, trajectories, phase_windows, generator),
        narrator,
        final_errors,
    )
    histories = phase_start_histories(trajectories[:starts])
    comparisons = proposal_comparisons(
        policy, world_model, make_reference, histories, k, PHASE_HORIZONS, generator, parallelism
    )
    return FidelityMeasure(
        names[0], names[1], str(held_out), replay, score(comparisons, narrator, final_errors)
    )
