"""The simulator as a world model: imagination by actually executing the actions in MuJoCo.

It is the fidelity reference for the learned world model (its "imagination" is the real outcome)
and the world model of the ablation without learned dynamics. It owns a private
:class:`~ups.tasks.nut_square.env.NutSquareEnv`, so imagining never disturbs the environment the
robot acts in, and it restores each sample's exact saved state
(:meth:`~ups.tasks.nut_square.env.NutSquareEnv.get_state`) before executing that sample's
actions, so its observations equal those a real execution of the same actions would produce.
The simulator is deterministic: the generator of :meth:`SimulatorWorldModel.imagine` is accepted
for the protocol and not used.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation
from ups.tasks.nut_square.env import ACTION_DIM, NutSquareEnv


@dataclass(frozen=True)
class SimulatorState:
    """The exact simulator state of each of the K imaginations, shape ``(K, S)``."""

    states: npt.NDArray[np.float64]

    @property
    def batch_size(self) -> int:
        return int(self.states.shape[0])

    def select(self, samples: Sequence[int]) -> SimulatorState:
        """:class:`~ups.imagine.protocols.SelectableState`: those samples' exact states."""
        return SimulatorState(self.states[list(samples)])


def checked_plans(
    state: SimulatorState, actions: npt.NDArray[np.floating[Any]]
) -> npt.NDArray[np.float64]:
    """``actions`` as float64 if they are one plan ``(H, 7)`` per imagined sample, else why not."""
    plans = np.asarray(actions, dtype=np.float64)
    k = state.batch_size
    if plans.ndim != 3 or plans.shape[0] != k or plans.shape[2] != ACTION_DIM:
        raise ValueError(f"actions must have shape (K={k}, H, {ACTION_DIM}), got {plans.shape}")
    return plans


class SimulatorWorldModel:
    """:class:`~ups.imagine.protocols.WorldModel` backed by the nut_square simulator."""

    def __init__(self, env: NutSquareEnv | None = None) -> None:
        self._env = env if env is not None else NutSquareEnv()

    @property
    def env(self) -> NutSquareEnv:
        return self._env

    def start(self, obs_history: list[Observation], k: int) -> SimulatorState:
        """K copies of the simulator state of the latest observation."""
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        if not obs_history:
            raise ValueError("the observation history is empty")
        state = obs_history[-1].sim_state
        if state is None:
            raise ValueError(
                "the simulator world model needs Observation.sim_state (observations from "
                "NutSquareEnv carry it)"
            )
        size = self._env.state_layout.size
        if np.shape(state) != (size,):
            raise ValueError(
                f"sim_state must be an exact NutSquareEnv state of length {size}, got shape "
                f"{np.shape(state)}"
            )
        return SimulatorState(np.tile(np.asarray(state, dtype=np.float64), (k, 1)))

    def imagine(
        self,
        state: SimulatorState,
        actions: npt.NDArray[np.floating[Any]],
        generator: np.random.Generator,
    ) -> tuple[SimulatorState, npt.NDArray[np.float64]]:
        """Run each sample's actions ``(K, H, 7)`` from its state -> observations ``(K, H, D)``."""
        actions = checked_plans(state, actions)
        k = state.batch_size
        horizon = actions.shape[1]
        env = self._env
        observations = np.empty((k, horizon, env.obs_dim))
        next_states = np.empty_like(state.states)
        for sample in range(k):
            env.restore(state.states[sample])
            for t in range(horizon):
                env.apply(actions[sample, t])
                observations[sample, t] = env.low_dim()
            next_states[sample] = env.get_state()
        return SimulatorState(next_states), observations
