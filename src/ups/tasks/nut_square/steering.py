"""The square-nut task as the steering loop drives it (:class:`ups.steer.environment.SteeringEnv`).

``execute`` runs the actions it is given on the simulator; the steering loop feeds it one chunk
at a time when it replays a sample closed loop (:mod:`ups.steer.execution`). The simulated
teleoperator is the scripted expert of the user's intended
mode, completing the current phase from wherever the robot is. After the last phase the task's
closing primitive opens the gripper and lifts it clear, because success is judged only once the
nut has been released.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation
from ups.steer.environment import TeleoperatedPhase
from ups.tasks.nut_square.conditions import DeploymentCondition, get_condition
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import complete_phase
from ups.tasks.nut_square.outcomes import MODES, PHASE_HORIZONS, place_outcome
from ups.tasks.nut_square.templates import NAME, PHASES

RELEASE_STEPS = 8
RETREAT_STEPS = 12
# Open the gripper in place, then move straight up: the OSC input is a normalised delta.
_RELEASE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
_RETREAT = np.array([0.0, 0.0, 0.6, 0.0, 0.0, 0.0, -1.0])


class NutSquareSteeringEnv:
    """Steering environment of ``nut_square`` on a :class:`NutSquareEnv`."""

    def __init__(
        self,
        env: NutSquareEnv | None = None,
        *,
        horizons: Mapping[str, int] | None = None,
        teleop_max_steps: int = 300,
        condition: str | DeploymentCondition = "nominal",
    ) -> None:
        """``condition`` is the deployment regime of the environment built here; an ``env``
        handed in keeps its own, which must then be the same."""
        resolved = get_condition(condition)
        if env is not None and env.condition != resolved:
            raise ValueError(
                f"the env handed in runs condition {env.condition.name!r}, not {resolved.name!r}: "
                "pass the condition to its NutSquareEnv instead"
            )
        # Executions chain two phases and possibly a teleoperated one: no time limit of its own.
        self.env = env if env is not None else NutSquareEnv(max_steps=10_000, condition=resolved)
        self._horizons = dict(horizons or PHASE_HORIZONS)
        missing = set(PHASES) - set(self._horizons)
        if missing:
            raise ValueError(f"horizons are missing for phases {sorted(missing)}")
        self.teleop_max_steps = teleop_max_steps

    @property
    def task(self) -> str:
        return NAME

    @property
    def phases(self) -> tuple[str, ...]:
        return PHASES

    def horizon(self, phase: str) -> int:
        return self._horizons[phase]

    def reset(self, seed: int) -> Observation:
        observation, _ = self.env.reset(seed=seed)
        return observation

    def execute(self, actions: npt.NDArray[np.floating[Any]]) -> list[Observation]:
        observations = []
        for action in np.asarray(actions):
            observation, finished = self.step(action)
            observations.append(observation)
            if finished:  # placed and released: the rest of the plan has nothing to do
                break
        return observations

    def step(self, action: npt.NDArray[np.floating[Any]]) -> tuple[Observation, bool]:
        observation, _, terminated, _, _ = self.env.step(action)
        return observation, terminated

    def teleoperate(self, phase: str, intent: str) -> TeleoperatedPhase:
        """The expert of ``intent`` finishes ``phase``, and first whatever earlier phase the
        real state is still in (a place phase entered with the nut not in hand starts with a
        re-grasp)."""
        if intent not in MODES:
            raise ValueError(f"nut_square intents are {MODES}, got {intent!r}")
        if phase not in PHASES:
            raise ValueError(f"nut_square phases are {PHASES}, got {phase!r}")
        actions: list[npt.NDArray[np.float64]] = []
        observations: list[Observation] = []
        completed = False
        for _ in PHASES:
            run = complete_phase(self.env, intent, max_steps=self.teleop_max_steps)
            actions.extend(run.actions)
            observations.extend(run.observations[:-1])
            final = run.observations[-1]
            completed = run.completed
            if not completed or PHASES.index(run.phase) >= PHASES.index(phase):
                break
        return TeleoperatedPhase(
            actions=np.asarray(actions).reshape(-1, 7),
            observations=observations,
            final=final,
            completed=completed,
        )

    def finish(self) -> list[Observation]:
        if place_outcome(self.env.low_dim(), require_release=True) != "failure":
            return []
        return self.execute(np.stack([_RELEASE] * RELEASE_STEPS + [_RETREAT] * RETREAT_STEPS))

    def achieved(self, intent: str) -> bool:
        return place_outcome(self.env.low_dim(), require_release=True) == intent

    def render(self, size: int) -> npt.NDArray[np.uint8]:
        return self.env.render("agentview", size)
