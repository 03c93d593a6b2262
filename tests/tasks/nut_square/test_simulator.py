from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from ups.imagine.protocols import Observation, WorldModel
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.simulator import SimulatorWorldModel


@pytest.fixture(scope="module")
def real() -> Iterator[NutSquareEnv]:
    env = NutSquareEnv()
    yield env
    env.close()


@pytest.fixture(scope="module")
def model() -> Iterator[SimulatorWorldModel]:
    world_model = SimulatorWorldModel()
    yield world_model
    world_model.env.close()


def _mid_episode(env: NutSquareEnv) -> list[Observation]:
    obs, _ = env.reset(seed=6)
    expert = ScriptedExpert("left")
    history = [obs]
    for _ in range(50):  # grasping
        obs, *_ = env.step(expert.act(obs))
        history.append(obs)
    return history


def test_imagination_equals_real_execution(real: NutSquareEnv, model: SimulatorWorldModel) -> None:
    assert isinstance(model, WorldModel)
    history = _mid_episode(real)
    rng = np.random.default_rng(0)
    chunks = rng.uniform(-1, 1, size=(2, 3, 8, 7))  # two chunks of K=3 plans, 8 steps each
    state = model.start(history[-2:], k=3)
    assert state.batch_size == 3
    state, first = model.imagine(state, chunks[0], np.random.default_rng(1))
    state, second = model.imagine(state, chunks[1], np.random.default_rng(2))
    assert first.shape == second.shape == (3, 8, 28)
    start = history[-1].sim_state
    assert start is not None
    for k in range(3):
        real.set_state(start)
        executed = np.array([real.step(a)[0].low_dim for a in np.concatenate(chunks[:, k])])
        np.testing.assert_array_equal(np.concatenate([first[k], second[k]]), executed)
        np.testing.assert_array_equal(state.states[k], real.get_state())
    # Different plans lead to different outcomes (the samples are not tied together).
    assert not np.allclose(second[0, -1], second[1, -1])


def test_a_selected_state_imagines_on_as_those_samples_execute(
    real: NutSquareEnv, model: SimulatorWorldModel
) -> None:
    history = _mid_episode(real)
    rng = np.random.default_rng(0)
    first, then = rng.uniform(-1, 1, size=(3, 6, 7)), rng.uniform(-1, 1, size=(2, 6, 7))
    state, _ = model.imagine(model.start(history[-2:], k=3), first, rng)
    picked = model.imagine(state.select([2, 0]), then, rng)[1]
    start = history[-1].sim_state
    assert start is not None
    for row, sample in enumerate([2, 0]):
        real.set_state(start)
        for action in first[sample]:
            real.step(action)
        executed = np.array([real.step(a)[0].low_dim for a in then[row]])
        np.testing.assert_array_equal(picked[row], executed)


def test_bad_requests_are_refused(real: NutSquareEnv, model: SimulatorWorldModel) -> None:
    obs, _ = real.reset(seed=0)
    with pytest.raises(ValueError, match="sim_state"):
        model.start([Observation(low_dim=obs.low_dim)], k=2)
    with pytest.raises(ValueError, match="k must"):
        model.start([obs], k=0)
    state = model.start([obs], k=2)
    with pytest.raises(ValueError, match=r"shape \(K=2"):
        model.imagine(state, np.zeros((3, 4, 7)), np.random.default_rng(0))
