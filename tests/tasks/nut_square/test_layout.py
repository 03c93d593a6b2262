from __future__ import annotations

import numpy as np
import pytest

from ups.tasks.nut_square.layout import (
    OBS_DIM,
    OBS_LAYOUT,
    join_obs,
    obs_field,
    obs_slice,
    split_obs,
)


def test_fields_tile_the_vector_in_order() -> None:
    assert OBS_DIM == 28
    start = 0
    for key, size in OBS_LAYOUT:
        assert obs_slice(key) == slice(start, start + size)
        start += size
    assert start == OBS_DIM
    assert len({key for key, _ in OBS_LAYOUT}) == len(OBS_LAYOUT)


def test_fields_of_a_batch_are_the_right_columns() -> None:
    batch = np.arange(3 * 2 * OBS_DIM, dtype=float).reshape(3, 2, OBS_DIM)
    # nut_pos follows eef_pos (3), eef_rot6 (6) and gripper_qpos (2): columns 11, 12, 13.
    np.testing.assert_array_equal(obs_field(batch, "nut_pos"), batch[..., 11:14])
    np.testing.assert_array_equal(obs_field(batch[0, 0], "nut_to_peg"), batch[0, 0, 25:28])


def test_split_and_join_are_inverse() -> None:
    vector = np.random.default_rng(0).normal(size=(5, OBS_DIM))
    np.testing.assert_array_equal(join_obs(split_obs(vector)), vector)


def test_bad_inputs_are_named() -> None:
    with pytest.raises(KeyError, match="unknown observation field 'nut'"):
        obs_slice("nut")
    with pytest.raises(ValueError, match="length 28"):
        obs_field(np.zeros(27), "eef_pos")
    fields = split_obs(np.zeros(OBS_DIM))
    del fields["nut_yaw"]
    with pytest.raises(KeyError, match="nut_yaw"):
        join_obs(fields)
