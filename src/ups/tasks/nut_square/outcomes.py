"""What counts as a grasp, a placement, and which of the two behaviour modes a placement is.

The behaviour modes
-------------------
The nut ends on the (square) peg with its handle facing **left** or **right** as seen from the
``agentview`` camera. The handle direction is the xy angle of (handle site - centre site), which
is the nut body's yaw ``psi`` (the handle sits on the nut's +x axis). The agentview camera looks
at the table from the far side (+x) towards the robot, so world +y is image-right (checked by
rendering a nut with ``psi = +90 deg``: its handle appears on the right of the image). Hence

- ``right``: nut on the peg and ``sin(psi) > 0`` (handle towards +y; the expert aims for +90 deg),
- ``left``:  nut on the peg and ``sin(psi) < 0`` (handle towards -y; the expert aims for -90 deg).

The split is the sign of the handle's y component, so every seated nut has exactly one mode and
the narrator, the evaluation and the simulated annotator can never disagree about a yaw.

Why each threshold (robust to the noise of a learned world model, which decodes the same
observation layout):

- a nut seated on the peg has its centre within about 1 cm of the peg axis (hole half-width
  22.75 mm vs. peg half-width 16 mm) and 2 cm below the peg body centre; lying flat on the table
  beside the peg its centre is at least 6 cm from the axis, and carried above the peg it is at
  least 15 cm higher. ``ON_PEG_XY = 3 cm`` (robosuite's own value) and ``ON_PEG_DZ = +2 cm``
  leave centimetres of margin on both sides.
- a lifted nut: its centre at least ``LIFT_HEIGHT = 3 cm`` above its resting height (it rests at
  0.83 m), and the grip site within ``HOLD_DISTANCE = 3.5 cm`` of the handle (the expert grips
  the handle 6 mm from its site).
- success is judged after release: the grip site at least ``RELEASE_DISTANCE = 6 cm`` from the
  handle, since robosuite's ``_check_success`` is already true while the fingers still hold it.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ups.tasks.nut_square.layout import obs_field

Mode = Literal["left", "right"]
MODES: tuple[Mode, Mode] = ("left", "right")
PlaceOutcome = Literal["left", "right", "failure"]

TABLE_TOP_Z = 0.82
NUT_REST_Z = 0.83
"""Height of the nut's centre when it lies flat on the table (or seated on the peg)."""
PEG_TOP_Z = 0.95
HANDLE_OFFSET = 0.054
"""Distance from the nut's centre to its handle site, along the nut's +x axis."""

MODE_YAW: dict[Mode, float] = {"left": -np.pi / 2, "right": np.pi / 2}
"""The nut yaw each mode's scripted expert places the nut at."""

ON_PEG_XY = 0.03
ON_PEG_DZ = 0.02
LIFT_HEIGHT = 0.03
HOLD_DISTANCE = 0.035
RELEASE_DISTANCE = 0.06
PHASE_LIFT_HEIGHT = 0.05
"""The grasp phase ends once the held nut is this far above its resting height."""

PHASE_HORIZONS: dict[str, int] = {"grasp": 80, "place": 224}
"""Recommended steps per phase (multiples of 8 and 16, the action and prediction horizons).

Measured on the 120 default demos (seed 0): the grasp phase ends at step 49 (median), 69 (90th
percentile), 75 (95th), 94 (max); the place phase lasts 133 / 181 / 222 / 302 steps.
"""


def check_mode(intent: str) -> Mode:
    """``intent`` as a mode, or a ValueError naming the modes (for intents from outside)."""
    if intent not in MODES:
        raise ValueError(f"nut_square intents are {MODES}, got {intent!r}")
    return intent


def nut_yaw(obs: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.floating[Any]]:
    """Handle direction ``psi`` in radians, in (-pi, pi], of one vector or a batch."""
    sin_cos = obs_field(obs, "nut_yaw")
    return np.arctan2(sin_cos[..., 0], sin_cos[..., 1])


def handle_side(obs: npt.NDArray[np.floating[Any]]) -> Mode:
    """The mode a seated nut would count as: the side its handle points to in agentview."""
    return "right" if float(obs_field(obs, "nut_yaw")[..., 0]) > 0 else "left"


def nut_on_peg(obs: npt.NDArray[np.floating[Any]]) -> bool:
    """The nut is around the peg: centred on its axis and below the peg's top."""
    offset = obs_field(obs, "nut_to_peg")
    return bool(np.hypot(offset[0], offset[1]) < ON_PEG_XY and offset[2] < ON_PEG_DZ)


def nut_held(obs: npt.NDArray[np.floating[Any]]) -> bool:
    """The grip site is at the nut's handle (fingers around it or about to be)."""
    return bool(np.linalg.norm(obs_field(obs, "handle_to_eef")) < HOLD_DISTANCE)


def nut_lifted(obs: npt.NDArray[np.floating[Any]], height: float = LIFT_HEIGHT) -> bool:
    return bool(obs_field(obs, "nut_pos")[2] > NUT_REST_Z + height)


def nut_released(obs: npt.NDArray[np.floating[Any]]) -> bool:
    return bool(np.linalg.norm(obs_field(obs, "handle_to_eef")) > RELEASE_DISTANCE)


def grasp_succeeded(obs: npt.NDArray[np.floating[Any]]) -> bool:
    """Outcome of the grasp phase: the nut is held by its handle and lifted off the table."""
    return nut_held(obs) and nut_lifted(obs)


def grasp_phase_done(obs: npt.NDArray[np.floating[Any]]) -> bool:
    """Phase-boundary criterion, usable on any rollout (expert, policy or imagined).

    The grasp phase (approach, grasp, lift) is over at the first step where the nut is held and
    at least :data:`PHASE_LIFT_HEIGHT` above its resting height; the place phase (carry, orient,
    lower, release, retreat) starts there.
    """
    return nut_held(obs) and nut_lifted(obs, PHASE_LIFT_HEIGHT)


def place_outcome(obs: npt.NDArray[np.floating[Any]], require_release: bool = True) -> PlaceOutcome:
    """Outcome of an episode from its final observation: ``left``, ``right`` or ``failure``.

    With ``require_release`` (the default, used to judge real episodes) a nut still held by the
    fingers is a failure, whatever its pose; the narrator, which judges imagined outcomes, looks
    at the nut's pose only.
    """
    if not nut_on_peg(obs) or (require_release and not nut_released(obs)):
        return "failure"
    return handle_side(obs)


def first_grasp_boundary(observations: npt.NDArray[np.floating[Any]]) -> int | None:
    """Index of the first observation of a sequence ``(T, D)`` that ends the grasp phase."""
    for t, obs in enumerate(np.asarray(observations)):
        if grasp_phase_done(obs):
            return t
    return None
