"""The simulator world model with each imagination's samples split over worker processes.

The simulator imagines K samples one after another (about 5 s for a grasp phase at K=10). The
samples are independent, and each is executed from its own exact saved state, so handing them
to several workers, each owning a simulator, gives exactly the observations of one simulator
in a fraction of the wall time. That serves the latency of one execution (a demo, a robot
waiting for its plan); a benchmark of many episodes is better served by running whole episodes
on the workers (:func:`ups.parallel.run_in_order`), which needs no splitting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation
from ups.parallel import Parallelism, Workers
from ups.tasks.nut_square.simulator import SimulatorState, SimulatorWorldModel, checked_plans

Samples = tuple[npt.NDArray[np.float64], npt.NDArray[np.floating[Any]]]
"""Some samples' exact states ``(k, S)`` and their actions ``(k, H, 7)``."""
Imagined = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]
"""Their next states ``(k, S)`` and observations ``(k, H, D)``."""


@dataclass(frozen=True)
class SimulatorSamples:
    """Imagining some samples, as a :class:`~ups.parallel.Job`: each worker owns a simulator."""

    def start(self) -> Callable[[Samples], Imagined]:
        model = SimulatorWorldModel()
        unused = np.random.default_rng(0)  # the simulator is deterministic

        def imagine(samples: Samples) -> Imagined:
            states, actions = samples
            following, observations = model.imagine(SimulatorState(states), actions, unused)
            return following.states, observations

        return imagine


class SplitSimulatorWorldModel:
    """:class:`~ups.imagine.protocols.WorldModel`: :class:`SimulatorWorldModel` with the
    samples of every imagination split evenly over ``workers`` processes.

    The workers stay up between imaginations; :meth:`close` (or leaving a ``with`` block) ends
    them. A simulator in this process checks the start states, as the plain model does.
    """

    def __init__(self, workers: int) -> None:
        self._workers = Workers(Parallelism(workers=workers, ray=""))
        self._job = SimulatorSamples()
        self._local = SimulatorWorldModel()

    def start(self, obs_history: list[Observation], k: int) -> SimulatorState:
        return self._local.start(obs_history, k)

    def imagine(
        self,
        state: SimulatorState,
        actions: npt.NDArray[np.floating[Any]],
        generator: np.random.Generator,
    ) -> tuple[SimulatorState, npt.NDArray[np.float64]]:
        """Each sample's actions ``(K, H, 7)`` run from its state, the samples split over the
        workers -> observations ``(K, H, D)``, exactly as :class:`SimulatorWorldModel`'s."""
        actions = checked_plans(state, actions)
        parts = np.array_split(np.arange(state.batch_size), self._workers.parallelism.workers)
        samples = [(state.states[p], actions[p]) for p in parts if len(p)]
        imagined = list(self._workers.run_in_order(self._job, samples))
        states = np.concatenate([following for following, _ in imagined])
        return SimulatorState(states), np.concatenate([observed for _, observed in imagined])

    def close(self) -> None:
        self._workers.close()
        self._local.env.close()

    def __enter__(self) -> SplitSimulatorWorldModel:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
