"""The square-nut task in the DAgger baselines: the simulated HG-DAgger human and the env adapter.

HG-DAgger's human watches the robot and takes over when its behaviour departs from what they
asked for (:class:`TakeoverMonitor`, read from the simulator's privileged low-dimensional state,
:mod:`ups.tasks.nut_square.layout`). Thresholds are in metres and radians; "held" and "on the
peg" are the outcome classifier's own tests (:mod:`ups.tasks.nut_square.outcomes`: the grip site
within ``HOLD_DISTANCE`` = 3.5 cm of the handle; the nut centre within 3 cm of the peg axis and
at most 2 cm above the peg body's centre, i.e. down around the peg).

**Take over** when any of these holds:

1. *closed on nothing*: the fingers are shut (gap below ``CLOSED_GAP`` = 2 cm: the handle
   between them keeps it at 3.0-3.9 cm in every held, lifted step of the 120 default
   demonstrations, and fingers shut on air stop at about 0.8 cm) and the nut is not held: the
   grasp missed, or the nut slipped out.
2. *dropped*: the nut has been lifted in the fingers (``grasp_succeeded``) earlier in the
   trajectory and is now neither held nor on the peg: it fell.
3. *wrong side*: the nut is over or around the peg (centre within ``COMMIT_XY`` = 3 cm of its
   axis) with its handle on the side the user did not ask for, and the robot has committed to
   it: it is lowering the nut (centre below ``COMMIT_Z`` = 0.98 m, 2 cm under the 1.0 m carry
   height, the bottom 2 cm above the peg's top) or has already turned the handle to within
   ``COMMIT_YAW`` = 20 deg of the wrong side's +-90 deg. Before that a wrong-looking handle
   may still be on its way round, and a person would wait.

4. *stalled*: over the last ``STALL_STEPS`` = 80 steps (4 s) neither the gripper nor the nut
   moved more than ``STALL_MOTION`` = 2 cm and the nut is not placed as asked: the robot
   hovers or dithers (seen in the shifted condition, where a policy left waiting for a state
   it never reaches would otherwise run out its time with nobody stepping in).

**Hand back** once the nut is held, lifted off the table (``grasp_phase_done``: 5 cm up) and its
handle within ``HANDBACK_YAW`` = 30 deg of the intended side's +-90 deg: every deviation above
is then undone (the nut is in the fingers, pointing the right way), and none can fire again at
that state, so control does not flicker.

The human acts with the scripted expert of the intended mode
(:class:`~ups.tasks.nut_square.expert.ScriptedExpert`), reset at each takeover: it infers its
stage from the state and re-plans from anywhere, as :func:`~.expert.complete_phase` relies on.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation, SeededPolicy
from ups.learn.dagger import DEFAULT_ALPHA, EnsembleGate, calibrate_threshold, chunk_start_histories
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.outcomes import (
    MODE_YAW,
    MODES,
    Mode,
    grasp_phase_done,
    grasp_succeeded,
    handle_side,
    nut_held,
    nut_on_peg,
    nut_yaw,
    place_outcome,
)

CLOSED_GAP = 0.02
COMMIT_XY = 0.03
COMMIT_Z = 0.98
COMMIT_YAW = np.radians(20.0)
HANDBACK_YAW = np.radians(30.0)
STALL_STEPS = 80
STALL_MOTION = 0.02


def finger_gap(obs: npt.NDArray[np.floating[Any]]) -> float:
    """Distance between the two finger joints (about 0.08 open)."""
    qpos = obs_field(obs, "gripper_qpos")
    return float(qpos[0] - qpos[1])


def _yaw_error(obs: npt.NDArray[np.floating[Any]], mode: Mode) -> float:
    """Angle (radians, in [0, pi]) between the handle and ``mode``'s placement yaw."""
    return float(abs(np.angle(np.exp(1j * (float(nut_yaw(obs)) - MODE_YAW[mode])))))


def closed_on_nothing(obs: npt.NDArray[np.floating[Any]]) -> bool:
    return bool(finger_gap(obs) < CLOSED_GAP and not nut_held(obs))


def dropped(obs: npt.NDArray[np.floating[Any]], was_lifted: bool) -> bool:
    return bool(was_lifted and not nut_held(obs) and not nut_on_peg(obs))


def committed_to_wrong_side(obs: npt.NDArray[np.floating[Any]], intent: Mode) -> bool:
    offset = obs_field(obs, "nut_to_peg")
    if np.hypot(offset[0], offset[1]) >= COMMIT_XY or handle_side(obs) == intent:
        return False
    wrong: Mode = "left" if intent == "right" else "right"
    lowering = float(obs_field(obs, "nut_pos")[2]) < COMMIT_Z
    return bool(lowering or _yaw_error(obs, wrong) < COMMIT_YAW)


def stalled(recent: Sequence[npt.NDArray[np.floating[Any]]]) -> bool:
    """``recent``: the last gripper and nut positions (6 values each), a full window of them."""
    if len(recent) < STALL_STEPS:
        return False
    window = np.asarray(recent)
    start = window[0]
    gripper = np.linalg.norm(window[:, :3] - start[:3], axis=1).max()
    nut = np.linalg.norm(window[:, 3:] - start[3:], axis=1).max()
    return bool(gripper < STALL_MOTION and nut < STALL_MOTION)


def back_on_track(obs: npt.NDArray[np.floating[Any]], intent: Mode) -> bool:
    return bool(grasp_phase_done(obs) and _yaw_error(obs, intent) < HANDBACK_YAW)


class TakeoverMonitor:
    """The simulated human watching the robot for the intent ``intent`` (a
    :class:`ups.steer.supervision.DeviationMonitor`: HG-DAgger's, and UPS's supervised
    intervention's); the rule and its thresholds are in the module docstring."""

    def __init__(self, intent: Mode) -> None:
        if intent not in MODES:
            raise ValueError(f"nut_square intents are {MODES}, got {intent!r}")
        self.intent: Mode = intent
        self.reset()

    def reset(self) -> None:
        self._was_lifted = False
        self._recent: deque[npt.NDArray[np.floating[Any]]] = deque(maxlen=STALL_STEPS)
        self.reason: str | None = None
        """Which deviation fired last (None before any)."""

    def _see(self, observation: Observation) -> npt.NDArray[np.floating[Any]]:
        obs = np.asarray(observation.low_dim)
        self._was_lifted = self._was_lifted or grasp_succeeded(obs)
        return obs

    def deviates(self, observation: Observation) -> bool:
        obs = self._see(observation)
        if place_outcome(obs) == self.intent:
            return False
        self._recent.append(np.concatenate([obs_field(obs, "eef_pos"), obs_field(obs, "nut_pos")]))
        checks = (
            ("closed on nothing", closed_on_nothing(obs)),
            ("dropped", dropped(obs, self._was_lifted)),
            ("wrong side", committed_to_wrong_side(obs, self.intent)),
            ("stalled", stalled(self._recent)),
        )
        fired = [name for name, hit in checks if hit]
        if fired:
            self.reason = fired[0]
            self._recent.clear()
        return bool(fired)

    def resolved(self, observation: Observation) -> bool:
        obs = self._see(observation)
        return back_on_track(obs, self.intent) or place_outcome(obs) == self.intent


class DaggerEnv:
    """:class:`NutSquareEnv` as the DAgger loop drives it (an ``InteractiveEnv``).

    A trajectory is over once the nut is placed and released, on either side; the time limit is
    the loop's (the wrapped environment's own is not used).
    """

    def __init__(self, env: NutSquareEnv | None = None) -> None:
        self.env = env if env is not None else NutSquareEnv()

    def reset(self, seed: int) -> Observation:
        observation, _ = self.env.reset(seed=seed)
        return observation

    def step(self, action: npt.NDArray[np.floating[Any]]) -> tuple[Observation, bool]:
        observation, _, terminated, _, _ = self.env.step(action)
        return observation, terminated

    def achieved(self, intent: str) -> bool:
        return place_outcome(self.env.low_dim()) == intent


def human_expert(intent: Mode) -> ScriptedExpert:
    """The simulated teleoperator: the noise-free expert of the user's intended mode."""
    return ScriptedExpert(intent)


def demo_histories(path: Path, obs_horizon: int, every: int) -> npt.NDArray[np.floating[Any]]:
    """The demonstrations' chunk-start histories (EnsembleDAgger's calibration states)."""
    from ups.policies.dataset import load_trajectories
    from ups.tasks.nut_square.layout import OBS_LAYOUT

    trajectories = load_trajectories(path, OBS_LAYOUT)
    return chunk_start_histories([t.observations for t in trajectories], obs_horizon, every)


def calibrated_gate(
    members: Sequence[SeededPolicy], demos: Path, alpha: float = DEFAULT_ALPHA, seed: int = 0
) -> tuple[EnsembleGate, npt.NDArray[np.float64]]:
    """EnsembleDAgger's gate for ``members`` (the base policy first), its threshold calibrated
    on the demonstrations' chunk-start states; also returns their disagreements.

    The gate is checked where the base policy plans a chunk, so it is calibrated on the same
    kind of state: every ``action_horizon``-th step of each demonstration.
    """
    base = members[0]
    histories = demo_histories(demos, base.obs_horizon, base.action_horizon)
    threshold, scores = calibrate_threshold(
        members, histories, np.random.default_rng(seed), alpha=alpha
    )
    return EnsembleGate(members, threshold, check_every=base.action_horizon), scores
