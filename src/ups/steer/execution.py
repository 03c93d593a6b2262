"""Running a chosen sample's plan on the real robot.

A plan of a :class:`~ups.imagine.protocols.SeededPolicy` is executed closed loop: chunk by
chunk, the policy sees the real observations and denoises the sample's own noise, so the robot
follows the behaviour the verifier chose while correcting what the world model imagined wrong.
Replaying the imagined actions open loop instead would inherit every centimetre of imagination
error (measured on the simulated task: open-loop plans imagined by the learned world model
almost never grasp in reality, while the same samples replayed closed loop grasp as often as the
policy does; see the README).
Plans of other policies run open loop. A :class:`~ups.imagine.protocols.StepAdjustedPolicy`
(a base policy with a learned correction) has each action adjusted at the real observation in
front of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation, Policy, SeededPolicy, StepAdjustedPolicy
from ups.steer.environment import SteeringEnv


@dataclass(frozen=True)
class ExecutedPlan:
    observations: list[Observation]
    """The real observation after each executed action."""
    actions: npt.NDArray[np.floating[Any]]
    """The actions the robot executed, ``(T, A)`` (fewer than planned if the task ended)."""


def execute_plan(
    env: SteeringEnv,
    policy: Policy,
    history: list[Observation],
    actions: npt.NDArray[np.floating[Any]],
    noises: npt.NDArray[np.float64] | None,
) -> ExecutedPlan:
    """Execute one sample: its ``actions`` ``(T, A)``, or with its ``noises`` ``(chunks, ...)``
    replayed closed loop from the real ``history`` (at least ``obs_horizon`` observations)."""
    if noises is None:
        real = env.execute(actions)
        return ExecutedPlan(real, actions[: len(real)])
    if not isinstance(policy, SeededPolicy):
        raise ValueError("noises were given but the policy cannot sample from noise")
    horizon, to = len(actions), policy.obs_horizon
    seen = list(history)
    observations: list[Observation] = []
    executed: list[npt.NDArray[np.floating[Any]]] = []
    for chunk, noise in enumerate(noises):
        steps = min(policy.action_horizon, horizon - chunk * policy.action_horizon)
        window = np.stack([o.low_dim for o in seen[-to:]])[None]
        planned = policy.sample_from_noise(window, noise[None])[0, :steps]
        if isinstance(policy, StepAdjustedPolicy):
            real, taken = _step_by_step(env, policy, seen[-1], planned)
        else:
            real, taken = env.execute(planned), planned
        observations.extend(real)
        executed.append(taken[: len(real)])
        seen.extend(real)
        if len(real) < steps:  # the task ended early
            break
    return ExecutedPlan(observations, np.concatenate(executed, axis=0))


def _step_by_step(
    env: SteeringEnv,
    policy: StepAdjustedPolicy,
    latest: Observation,
    planned: npt.NDArray[np.floating[Any]],
) -> tuple[list[Observation], npt.NDArray[np.floating[Any]]]:
    """``planned`` ``(T, A)`` taken one action at a time, each adjusted at the real
    observation in front of it: the observations after them and the actions taken."""
    observations: list[Observation] = []
    taken = []
    for action in planned:
        taken.append(policy.adjust(np.asarray(latest.low_dim)[None], action[None])[0])
        latest, finished = env.step(taken[-1])
        observations.append(latest)
        if finished:
            break
    return observations, np.asarray(taken)
