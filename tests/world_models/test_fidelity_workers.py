"""The fidelity measure's proposal replays on worker processes: the comparisons of one process,
in the order of the starts. Real short proposals of the shipped policy and world model, each
executed closed loop in the simulator."""

from __future__ import annotations

import numpy as np

from ups.imagine.protocols import Observation
from ups.parallel import Parallelism
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.shipped import shipped_policy, shipped_world_model
from ups.tasks.nut_square.simulator import SimulatorWorldModel
from ups.world_models.fidelity import Comparison, proposal_comparisons

HORIZONS = {"grasp": 8, "place": 12}
K = 2


def _starts() -> list[tuple[str, list[Observation]]]:
    """Three starts, told apart by their phase's horizon: grasp, place, grasp."""
    env = NutSquareEnv()
    starts = []
    for seed, phase in ((11, "grasp"), (12, "place"), (13, "grasp")):
        observation, _ = env.reset(seed=seed)
        starts.append((phase, [observation, observation]))
    env.close()
    return starts


def _comparisons(workers: int) -> list[Comparison]:
    return proposal_comparisons(
        shipped_policy(),
        shipped_world_model(),
        SimulatorWorldModel,
        _starts(),
        K,
        HORIZONS,
        np.random.default_rng(0),
        Parallelism(workers=workers),
    )


def test_two_workers_give_the_comparisons_of_one() -> None:
    one, two = _comparisons(1), _comparisons(2)
    assert [c.phase for c in two] == ["grasp"] * K + ["place"] * K + ["grasp"] * K
    assert [len(c.real) for c in two] == [8] * K + [12] * K + [8] * K
    for a, b in zip(one, two, strict=True):
        assert a.phase == b.phase
        assert np.array_equal(a.imagined, b.imagined)
        assert np.array_equal(a.real, b.real)
        assert np.array_equal(a.actions, b.actions)
    # the K samples of a start are different plans (each its own noise), not copies
    assert not np.array_equal(two[0].actions, two[1].actions)
