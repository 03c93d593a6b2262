"""The low-dimensional observation vector of the square-nut task: named fields, one flat vector.

Policies and world models consume (and learned world models predict) a flat float vector; the
narrator, the outcome classifier and the scripted expert read named quantities out of it. The
layout below is the single definition both sides share, so a decoded (imagined) vector can be
interpreted exactly like a real one. All positions are in the world frame, in metres; the world
frame has +x pointing away from the robot base, +y to the right as seen from the ``agentview``
camera (which looks at the table from the far side, towards the robot) and +z up.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # the world model's torch is not needed to read a layout
    from ups.world_models.ensemble import TiedChange

OBS_LAYOUT: tuple[tuple[str, int], ...] = (
    # Position of the gripper's grip site (the point between the fingertips).
    ("eef_pos", 3),
    # First two columns of the grip site's rotation matrix (the "6D" rotation representation):
    # unlike a quaternion it has no sign flips, so learned models see a continuous signal.
    ("eef_rot6", 6),
    # The two finger joint positions (about +-0.04 open, about +-0.0 closed on nothing).
    ("gripper_qpos", 2),
    # Centre of the square nut.
    ("nut_pos", 3),
    # (sin, cos) of the nut's yaw, which is also the direction its handle points in the xy plane.
    ("nut_yaw", 2),
    # The nut's own z axis in the world frame: (0, 0, 1) when it lies flat, tilted when it rests
    # on the peg's top or leans against it.
    ("nut_up", 3),
    # nut_pos - eef_pos: where the nut is relative to the gripper.
    ("nut_to_eef", 3),
    # handle_pos - eef_pos: where the nut's handle (the grasp point) is relative to the gripper.
    ("handle_to_eef", 3),
    # nut_pos - peg_pos (peg body centre, 0.10 m below the peg's top): a nut seated on the peg
    # has a horizontal offset of at most about 1 cm and a vertical offset of about -0.02 m.
    ("nut_to_peg", 3),
)
"""Names and sizes of the fields of the observation vector, in order."""

OBS_DIM: int = sum(size for _, size in OBS_LAYOUT)
"""Length of the observation vector (28)."""


def _field_slices() -> dict[str, slice]:
    slices: dict[str, slice] = {}
    start = 0
    for key, size in OBS_LAYOUT:
        slices[key] = slice(start, start + size)
        start += size
    return slices


OBS_SLICES: Mapping[str, slice] = _field_slices()
"""Slice of each field within the vector."""


def obs_slice(key: str) -> slice:
    """Where field ``key`` sits in the observation vector."""
    try:
        return OBS_SLICES[key]
    except KeyError:
        known = ", ".join(OBS_SLICES)
        raise KeyError(f"unknown observation field '{key}' (fields: {known})") from None


def _check_width(obs: npt.NDArray[np.floating[Any]]) -> None:
    if obs.ndim == 0 or obs.shape[-1] != OBS_DIM:
        raise ValueError(
            f"expected observation vectors of length {OBS_DIM} in the last axis "
            f"(nut_square layout), got an array of shape {obs.shape}"
        )


def obs_field(obs: npt.NDArray[np.floating[Any]], key: str) -> npt.NDArray[np.floating[Any]]:
    """Field ``key`` of one vector ``(D,)`` or of a batch ``(..., D)``; a view, not a copy."""
    obs = np.asarray(obs)
    _check_width(obs)
    return obs[..., obs_slice(key)]


def split_obs(obs: npt.NDArray[np.floating[Any]]) -> dict[str, npt.NDArray[np.floating[Any]]]:
    """All fields of one vector or a batch of vectors, by name."""
    obs = np.asarray(obs)
    _check_width(obs)
    return {key: obs[..., s] for key, s in OBS_SLICES.items()}


def join_obs(fields: Mapping[str, npt.NDArray[np.floating[Any]]]) -> npt.NDArray[np.float64]:
    """The observation vector(s) made of ``fields`` (the inverse of :func:`split_obs`)."""
    missing = [key for key, _ in OBS_LAYOUT if key not in fields]
    if missing:
        raise KeyError(f"cannot build an observation vector: fields missing: {', '.join(missing)}")
    parts = []
    for key, size in OBS_LAYOUT:
        part = np.asarray(fields[key], dtype=np.float64)
        if part.shape[-1] != size:
            raise ValueError(f"field '{key}' must have size {size} in its last axis: {part.shape}")
        parts.append(part)
    return np.concatenate(parts, axis=-1)


FieldTies = Mapping[str, tuple[tuple[str, float], ...]]
"""``field -> ((source field, weight), ...)``: the field's change is the weighted sum of its
sources' changes, component by component (fields of equal size)."""


NUT_POSITION_TIES: FieldTies = {
    "nut_to_eef": (("nut_pos", 1.0), ("eef_pos", -1.0)),
    "nut_to_peg": (("nut_pos", 1.0),),
}
"""The layout's own definitions as ties of changes: the relative fields follow the nut's and
the gripper's positions (the peg does not move)."""


def tied_dimensions(ties: FieldTies) -> tuple[TiedChange, ...]:
    """Field-level ties as the per-dimension ties of
    :attr:`ups.world_models.ensemble.EnsembleWorldModelConfig.tied_changes`, in the given order.

    The layout holds the nut's position three times (absolute, relative to the gripper,
    relative to the peg); the peg does not move, so the three change together, and a world
    model that predicts each on its own lets them drift apart.
    """
    result: list[TiedChange] = []
    for target, sources in ties.items():
        size = _size(target)
        if any(_size(source) != size for source, _ in sources):
            raise ValueError(f"field '{target}' can only be tied to fields of size {size}")
        start = obs_slice(target).start
        for k in range(size):
            tied = tuple((obs_slice(source).start + k, float(w)) for source, w in sources)
            result.append((start + k, tied))
    return tuple(result)


def _size(key: str) -> int:
    field = obs_slice(key)
    return int(field.stop) - int(field.start)


def unit_vector_dimensions() -> tuple[tuple[int, ...], ...]:
    """The layout's unit vectors as groups of dimensions: the two columns of the grip site's
    rotation, the (sin, cos) of the nut's yaw and the nut's up axis."""
    rotation = int(obs_slice("eef_rot6").start)
    groups = [tuple(range(rotation, rotation + 3)), tuple(range(rotation + 3, rotation + 6))]
    for key in ("nut_yaw", "nut_up"):
        field = obs_slice(key)
        groups.append(tuple(range(int(field.start), int(field.stop))))
    return tuple(groups)


def nut_pose_dimensions() -> tuple[tuple[int, ...], ...]:
    """The nut's own pose (position, yaw, up axis) as one moving group of
    :attr:`ups.world_models.ensemble.EnsembleWorldModelConfig.moving_groups`: the nut moves
    only when the gripper carries or pushes it, or when it falls; the relative fields follow
    from it by the ties."""
    dimensions = range(OBS_DIM)
    return (
        tuple(d for key in ("nut_pos", "nut_yaw", "nut_up") for d in dimensions[obs_slice(key)]),
    )
