from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ups.tasks.nut_square.layout import (
    NUT_POSITION_TIES,
    OBS_DIM,
    OBS_LAYOUT,
    join_obs,
    obs_field,
    obs_slice,
    split_obs,
    tied_dimensions,
    unit_vector_dimensions,
)
from ups.tasks.nut_square.presets import WORLD_MODEL
from ups.world_models.ensemble import change_map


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


def test_field_ties_become_per_dimension_ties_in_order() -> None:
    ties = {"nut_pos": (("eef_pos", 1.0), ("nut_to_eef", 1.0)), "nut_to_peg": (("nut_pos", 1.0),)}
    # nut_pos is 11-13, eef_pos 0-2, nut_to_eef 19-21, nut_to_peg 25-27
    assert tied_dimensions(ties) == (
        (11, ((0, 1.0), (19, 1.0))),
        (12, ((1, 1.0), (20, 1.0))),
        (13, ((2, 1.0), (21, 1.0))),
        (25, ((11, 1.0),)),
        (26, ((12, 1.0),)),
        (27, ((13, 1.0),)),
    )
    with pytest.raises(ValueError, match="'nut_pos' can only be tied to fields of size 3"):
        tied_dimensions({"nut_pos": (("nut_yaw", 1.0),)})


def test_what_the_shipped_world_model_imposes_on_imagination_holds_in_the_simulator(
    expert_rollouts: dict[tuple[str, int], Any],
) -> None:
    config = WORLD_MODEL
    assert config.tied_changes == tied_dimensions(NUT_POSITION_TIES)
    assert config.unit_vectors == unit_vector_dimensions() != ()
    mapping = change_map(config).numpy().astype(np.float64)
    for rollout in expert_rollouts.values():
        changes = np.diff(rollout.low_dim, axis=0)
        np.testing.assert_allclose(changes @ mapping, changes, atol=1e-6)
        for group in config.unit_vectors:
            np.testing.assert_allclose(
                np.linalg.norm(rollout.low_dim[:, list(group)], axis=-1), 1.0, atol=1e-5
            )
