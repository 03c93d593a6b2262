from __future__ import annotations

import numpy as np
import pytest

from ups.imagine.protocols import Observation
from ups.tasks.nut_square.env import NutSquareEnv, image_key
from ups.tasks.nut_square.layout import obs_field


def _random_actions(seed: int, count: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(count, 7))


def test_reset_depends_on_the_seed_only(env: NutSquareEnv) -> None:
    first, _ = env.reset(seed=7)
    for action in _random_actions(0, 10):
        env.step(action)
    env.reset(seed=3)
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first.sim_state, again.sim_state)
    np.testing.assert_array_equal(first.low_dim, again.low_dim)
    other, _ = env.reset(seed=8)
    assert not np.allclose(obs_field(other.low_dim, "nut_pos"), obs_field(first.low_dim, "nut_pos"))


def test_observation_matches_the_simulator(env: NutSquareEnv) -> None:
    env.reset(seed=5)
    for action in _random_actions(1, 5):
        obs, *_ = env.step(action)
    sim = env.robosuite_env.sim
    data = sim.data
    np.testing.assert_allclose(
        obs_field(obs.low_dim, "eef_pos"), data.get_site_xpos("gripper0_right_grip_site")
    )
    nut = data.get_body_xpos("SquareNut_main")
    np.testing.assert_allclose(obs_field(obs.low_dim, "nut_pos"), nut)
    np.testing.assert_allclose(
        obs_field(obs.low_dim, "nut_to_peg"), nut - data.get_body_xpos("peg1")
    )
    # The handle direction from the two sites equals the yaw field (and the quaternion's yaw).
    handle = data.get_site_xpos("SquareNut_handle_site") - data.get_site_xpos(
        "SquareNut_center_site"
    )
    angle = np.arctan2(handle[1], handle[0])
    np.testing.assert_allclose(obs_field(obs.low_dim, "nut_yaw"), [np.sin(angle), np.cos(angle)])
    w, x, y, z = data.get_body_xquat("SquareNut_main")
    assert np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(angle)


def _replay(env: NutSquareEnv, actions: np.ndarray) -> np.ndarray:
    return np.array([env.step(a)[0].low_dim for a in actions])


def test_a_restored_state_replays_exactly_even_in_another_env(env: NutSquareEnv) -> None:
    actions = _random_actions(2, 45)
    env.reset(seed=11)
    for action in actions[:15]:
        env.step(action)
    saved = env.get_state()
    original = _replay(env, actions[15:])
    other = NutSquareEnv(seed=99)
    other.reset(seed=4)
    _replay(other, _random_actions(3, 7))
    restored = other.set_state(saved)
    np.testing.assert_array_equal(restored.sim_state, saved)
    np.testing.assert_array_equal(_replay(other, actions[15:]), original)
    env.set_state(saved)
    np.testing.assert_array_equal(_replay(env, actions[15:]), original)
    other.close()


def test_a_robomimic_state_row_restores_the_pose(env: NutSquareEnv) -> None:
    env.reset(seed=12)
    for action in _random_actions(4, 10):
        obs, *_ = env.step(action)
    row = env.flat_state()
    assert row.shape == (env.state_layout.flat_size,) == (45,)
    env.reset(seed=13)
    np.testing.assert_allclose(env.set_state(row).low_dim, obs.low_dim, atol=1e-12)
    np.testing.assert_allclose(env.observe_flat_state(row), obs.low_dim, atol=1e-12)


def test_bad_inputs_are_refused(env: NutSquareEnv) -> None:
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full(7, np.nan))
    with pytest.raises(ValueError, match="length"):
        env.set_state(np.zeros(10))
    with pytest.raises(ValueError, match="unknown camera"):
        NutSquareEnv(cameras=["nowhere"])


def test_truncation_and_success_flags() -> None:
    short = NutSquareEnv(max_steps=3)
    short.reset(seed=0)
    flags = [short.step(np.zeros(7))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    short.close()


def _nut_pixels(env: NutSquareEnv, nut_xy: tuple[float, float]) -> tuple[float, float]:
    """Row and column centroid of the pixels that change when the nut is moved to nut_xy."""
    sim = env.robosuite_env.sim
    joint = env.robosuite_env.nuts[0].joints[0]
    sim.data.set_joint_qpos(joint, np.array([0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0]))
    sim.forward()
    empty = env.observation().images[image_key("agentview")].astype(int)
    sim.data.set_joint_qpos(joint, np.array([*nut_xy, 0.83, 1.0, 0.0, 0.0, 0.0]))
    sim.forward()
    frame = env.observation().images[image_key("agentview")].astype(int)
    rows, cols = np.nonzero(np.abs(frame - empty).sum(axis=2) > 30)
    assert len(rows) > 5, "the nut is not visible"
    return float(rows.mean()), float(cols.mean())


def test_images_are_upright_with_world_y_to_the_right() -> None:
    cams = NutSquareEnv(cameras=True)
    obs, _ = cams.reset(seed=0)
    assert isinstance(obs, Observation)
    for camera in ("agentview", "robot0_eye_in_hand"):
        frame = obs.images[image_key(camera)]
        assert frame.shape == (84, 84, 3) and frame.dtype == np.uint8
    # agentview looks from +x towards the robot: +y is image-right, and the table's near edge
    # (larger x) is lower in an upright image.
    _, col_left = _nut_pixels(cams, (0.0, -0.15))
    _, col_right = _nut_pixels(cams, (0.0, 0.15))
    row_far, _ = _nut_pixels(cams, (-0.15, 0.0))
    row_near, _ = _nut_pixels(cams, (0.15, 0.0))
    assert col_right > col_left + 10
    assert row_near > row_far + 5
    cams.close()
