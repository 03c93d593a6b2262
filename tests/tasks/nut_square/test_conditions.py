"""Deployment conditions: nominal resets stay robosuite's own, shifted ones move only the nut."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from typer.testing import CliRunner

from ups.cli.main import app
from ups.tasks.nut_square.conditions import DeploymentCondition, get_condition
from ups.tasks.nut_square.env import ENV_NAME, NutSquareEnv, robosuite_kwargs
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.steering import NutSquareSteeringEnv

# robosuite 1.5.2's own square-nut placement (NutAssembly._load_model), and the shifted
# condition's documented one, written out here rather than read from the module under test.
NOMINAL_X = (-0.115, -0.11)
NOMINAL_Y = (0.11, 0.225)
SHIFTED_X = (-0.06, 0.0)
SHIFTED_Y = NOMINAL_Y

# Nut centre and yaw of two seeds' resets, recorded before conditions existed.
RECORDED = {
    0: (-0.11135252, 0.17251687, -23.373927),
    3: (-0.11420131, 0.19447637, 40.921927),
}
SHIFTED_SEEDS = range(5_200_000, 5_200_012)


@pytest.fixture(scope="module")
def shifted() -> Iterator[NutSquareEnv]:
    environment = NutSquareEnv(condition="shifted")
    yield environment
    environment.close()


def _nut(observation_low_dim: np.ndarray) -> tuple[float, float, float]:
    x, y, _ = obs_field(observation_low_dim, "nut_pos")
    sin, cos = obs_field(observation_low_dim, "nut_yaw")
    return float(x), float(y), float(np.degrees(np.arctan2(sin, cos)))


def test_nominal_resets_are_robosuites_own_and_unchanged(env: NutSquareEnv) -> None:
    import robosuite

    # The shared env is built without a condition: the default must be the nominal one.
    assert env.condition is get_condition("nominal") and env.condition.is_nominal
    raw = robosuite.make(ENV_NAME, seed=0, **robosuite_kwargs())
    for seed in (0, 3, 17, 100_000, 5_000_000):
        raw.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        raw.reset()
        observation, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(env.flat_state(), raw.sim.get_state().flatten())
        if seed in RECORDED:
            np.testing.assert_allclose(_nut(observation.low_dim), RECORDED[seed], atol=1e-5)
    sampler = env.robosuite_env.placement_initializer.samplers["SquareNutSampler"]
    assert (tuple(sampler.x_range), tuple(sampler.y_range)) == (NOMINAL_X, NOMINAL_Y)
    raw.close()


def test_shifted_nuts_start_in_the_documented_range_outside_the_nominal_one(
    shifted: NutSquareEnv,
) -> None:
    condition = get_condition("shifted")
    assert (condition.x_range, condition.y_range) == (SHIFTED_X, SHIFTED_Y)
    starts = np.array([_nut(shifted.reset(seed=seed)[0].low_dim) for seed in SHIFTED_SEEDS])
    x, y = starts[:, 0], starts[:, 1]
    assert np.all((x >= SHIFTED_X[0]) & (x <= SHIFTED_X[1]))
    assert np.all((y >= SHIFTED_Y[0]) & (y <= SHIFTED_Y[1]))
    assert np.all(x > NOMINAL_X[1] + 0.05), "every shifted nut lies 5 cm beyond the demos' range"
    # Spread over the range, not a constant: the draws are robosuite's uniform ones.
    assert np.ptp(x) > 0.5 * (SHIFTED_X[1] - SHIFTED_X[0])
    assert np.ptp(starts[:, 2]) > 90


def test_shifted_resets_depend_on_the_seed_only_and_move_only_the_nut(
    shifted: NutSquareEnv, env: NutSquareEnv
) -> None:
    seed = SHIFTED_SEEDS[0]
    first, _ = shifted.reset(seed=seed)
    for action in np.random.default_rng(0).uniform(-1, 1, size=(5, 7)):
        shifted.step(action)
    shifted.reset(seed=seed + 1)
    again, _ = shifted.reset(seed=seed)
    np.testing.assert_array_equal(first.sim_state, again.sim_state)
    # Same seed, same random draws: the robot's start, the nut's y and yaw are the nominal
    # ones, and its x is the same uniform draw mapped onto the shifted range.
    nominal, _ = env.reset(seed=seed)
    np.testing.assert_array_equal(shifted.arm_joint_positions(), env.arm_joint_positions())
    x, y, yaw = _nut(first.low_dim)
    x0, y0, yaw0 = _nut(nominal.low_dim)
    assert (y, yaw) == pytest.approx((y0, yaw0), abs=1e-9)
    fraction = (x0 - NOMINAL_X[0]) / (NOMINAL_X[1] - NOMINAL_X[0])
    assert x == pytest.approx(SHIFTED_X[0] + fraction * (SHIFTED_X[1] - SHIFTED_X[0]), abs=1e-9)


def test_unknown_conditions_are_refused_by_name() -> None:
    message = r"unknown deployment condition 'sideways' \(known: nominal, shifted\)"
    with pytest.raises(ValueError, match=message):
        get_condition("sideways")
    with pytest.raises(ValueError, match=message):
        NutSquareEnv(condition="sideways")
    with pytest.raises(ValueError, match=message):
        NutSquareSteeringEnv(condition="sideways")
    result = CliRunner().invoke(app, ["task", "nut-square", "evaluate", "--condition", "sideways"])
    assert result.exit_code == 2
    assert "--condition sideways: must be one of nominal, shifted" in result.output


def test_a_steering_env_refuses_an_env_of_another_condition(env: NutSquareEnv) -> None:
    with pytest.raises(ValueError, match="runs condition 'nominal', not 'shifted'"):
        NutSquareSteeringEnv(env, condition="shifted")
    assert NutSquareSteeringEnv(env, condition="nominal").env is env


def test_conditions_reject_inverted_ranges_and_nuts_at_the_peg() -> None:
    with pytest.raises(ValueError, match="low, high"):
        DeploymentCondition("bad", "inverted", nut_x_range=(0.1, 0.0))
    with pytest.raises(ValueError, match="of the peg"):
        DeploymentCondition("bad", "on the peg", nut_x_range=(0.2, 0.25), nut_y_range=(0.05, 0.1))
