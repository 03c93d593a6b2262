"""A scripted, state-based expert that places the square nut in either behaviour mode.

It is reactive: every step it decides from the current state what to do, keeping only a little
memory (its current stage and planned gripper yaw), so it can take over from any state — the
start of an episode, a nut already in the fingers (turned for either mode), a nut dropped on the
table — which is what the simulated teleoperator needs when it completes a phase. (Re-grasping a
nut already seated on the peg works less often: the arm is stretched out over the peg.)

What makes it reliable (see shared/notes/simulation.md):

- the gripper yaw is planned once per grasp so that both the grasp (fingers across the handle)
  and the placement (nut yaw at the mode's target) keep the Panda's joint 7 inside its limits
  with a margin; the yaw is then driven along that planned path, never the "short way round";
- the nut is carried with its centre at ``CARRY_Z`` (above the peg's top at 0.95 m), steering on
  the nut's measured position and yaw (it swings a little in the fingers), and lowered only once
  it is aligned over the peg and nearly still;
- the grasp is checked during the lift and the nut re-grasped if it does not follow;
- the OSC reaches only about a third of a constant per-step delta, so commands are a clipped
  proportional law on the pose error with a gain of about 3.

Stages: grasp phase = approach, descend, close, lift; place phase = carry, lower, release,
retreat, then done (hold still). The grasp phase ends where
:func:`~ups.tasks.nut_square.outcomes.grasp_phase_done` first holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation
from ups.policies.action_noise import ActionNoise
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.outcomes import (
    MODE_YAW,
    MODES,
    NUT_REST_Z,
    PEG_TOP_Z,
    Mode,
    grasp_phase_done,
    nut_held,
    nut_on_peg,
    nut_yaw,
    place_outcome,
)

Stage = Literal[
    "approach", "descend", "close", "lift", "carry", "lower", "release", "retreat", "done"
]
Phase = Literal["grasp", "place", "done"]

GRASP_STAGES: frozenset[Stage] = frozenset({"approach", "descend", "close", "lift"})

POS_SCALE = 0.05
"""Metres per unit of the OSC position command."""
ORI_SCALE = 0.5
"""Radians per unit of the OSC orientation command."""
GAIN = 3.0

GRASP_ALONG_HANDLE = 0.062
"""Where the fingers close, measured from the nut centre along the handle (handle site: 0.054,
ring edge 0.044, handle end 0.079)."""
GRASP_Z = 0.834
HOVER_DZ = 0.07
CARRY_Z = 1.0
NUT_HALF_HEIGHT = 0.01
SEAT_Z = NUT_REST_Z + 0.004
RETREAT_DZ = 0.12
BACK_OFF = np.array([0.0, 0.0, 0.05])
"""Where the gripper heads (relative to itself) while opening to re-grasp a lost nut."""
Q7_LIMIT = 2.8973
Q7_MARGIN = 0.45
Q7_TAKEOVER_MARGIN = 0.1
Q7_PER_CCW_YAW = 1.15
Q7_PER_CW_YAW = 0.9
"""How far joint 7 moves per radian the held nut turns counter-clockwise (it falls) and
clockwise (it rises), measured over the peg: the other joints take up more of a clockwise turn.
A half turn from a wrist near the middle of its range therefore fits clockwise only (the half
turns of reset seeds 0-299: every clockwise one from joint 7 near 0 placed the nut; the one
counter-clockwise, seed 17 "left", ran joint 7 into its limit 0.56 rad short)."""
MAX_YAW_STEP = 0.6
ROTATE_WITHIN = 0.15
"""The nut is turned to its placement yaw only within this distance of the peg: close to the
robot base the OSC turns the gripper with joint 5 instead of joint 7, which drags the arm
backwards until joint 4 hits its limit."""
TAKEOVER_LOWER_XY = 0.01
"""A held nut taken over within this of the peg axis (m), aligned, goes straight to lowering."""
CLOSE_STEPS = 8
RELEASE_STEPS = 6
WRIST_STATE_INDEX = 1 + 6
"""Joint 7 in a simulator state: both state layouts start with time, then qpos (arm joints
first)."""


def gripper_yaw(obs: npt.NDArray[np.floating[Any]]) -> float:
    """Direction (radians) of the fingers' closing axis in the xy plane (the grip site's x)."""
    x_axis = obs_field(obs, "eef_rot6")[:3]
    return float(np.arctan2(x_axis[1], x_axis[0]))


def down_rotation(yaw: float) -> npt.NDArray[np.float64]:
    """Grip-site orientation pointing straight down with the closing axis at ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def rotation_vector(rot: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Axis-angle vector of a rotation matrix (angle in [0, pi])."""
    cos_angle = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos_angle))
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-8:
        return np.asarray(0.5 * axis)
    if np.pi - angle < 1e-6:
        # Near a half turn the antisymmetric part vanishes; take the axis from the diagonal.
        diag = np.sqrt(np.clip((np.diag(rot) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(diag))
        axis = (rot[:, k] + np.eye(3)[:, k]) / (2.0 * diag[k])
        return np.asarray(angle * axis / np.linalg.norm(axis))
    return np.asarray(angle * axis / (2.0 * np.sin(angle)))


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


def _current_rotation(obs: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    rot6 = obs_field(obs, "eef_rot6")
    x_axis, y_axis = rot6[:3], rot6[3:]
    return np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=1)


@dataclass(frozen=True)
class YawPlan:
    """Unwrapped gripper yaws (relative to the yaw at planning time) for grasp and placement."""

    grasp: float
    place_offset: float
    """Yaw change applied to the gripper after the grasp, equal to the nut's rotation."""


def plan_yaws(
    handle_yaw: float, gripper_yaw_now: float, q7_now: float, target_nut_yaw: float
) -> YawPlan:
    """Choose the grasp yaw (of the two finger orientations across the handle) and the direction
    of the nut's rotation so that joint 7 stays within its limits at grasp and at placement.

    Joint 7 turns against the gripper's yaw (measured: q7 falls about 1.2 rad per rad of yaw);
    the plan uses a slope of 1 and a margin wide enough for the difference.
    """
    limit = Q7_LIMIT - Q7_MARGIN
    best: tuple[float, YawPlan] | None = None
    fallback: tuple[float, YawPlan] | None = None
    base = _wrap(handle_yaw + np.pi / 2 - gripper_yaw_now)
    rotation = _wrap(target_nut_yaw - handle_yaw)
    for grasp_delta in (base - 2 * np.pi, base - np.pi, base, base + np.pi, base + 2 * np.pi):
        for place_delta in (rotation - 2 * np.pi, rotation, rotation + 2 * np.pi):
            q7_grasp = q7_now - grasp_delta
            q7_place = q7_grasp - place_delta
            cost = abs(grasp_delta) + abs(place_delta)
            plan = YawPlan(gripper_yaw_now + grasp_delta, place_delta)
            excess = max(abs(q7_grasp), abs(q7_place)) - limit
            if excess <= 0:
                if best is None or cost < best[0]:
                    best = (cost, plan)
            elif fallback is None or excess < fallback[0]:
                fallback = (excess, plan)
    chosen = best if best is not None else fallback
    assert chosen is not None
    return chosen[1]


class ScriptedExpert:
    """The expert for one behaviour mode; optionally adds Gaussian noise to its actions.

    Call :meth:`act` with each :class:`Observation` (its ``sim_state`` must be set: the expert
    reads the wrist joint angle from it to respect joint limits). :attr:`phase` tells which
    phase the expert is in after the last call.

    With noise, :meth:`act` returns the noisy action (the one to execute) and
    :attr:`clean_action` keeps the expert's own choice for the same state: that is the label of
    DART-style demonstrations (Laskey et al., 2017), which execute perturbed actions so that the
    demos visit the states a learner drifts into, yet teach the expert's correction there.
    """

    def __init__(
        self,
        mode: Mode,
        *,
        action_noise: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        noise = ActionNoise(action_noise)
        if noise.std > 0 and rng is None:
            raise ValueError("an expert with action noise needs an explicit rng")
        self.mode: Mode = mode
        self._noise = noise if noise.std > 0 else None
        self._rng = rng
        self.clean_action: npt.NDArray[np.float64] | None = None
        """The noise-free action of the last :meth:`act` call (None before the first)."""
        self.reset()

    def reset(self) -> None:
        """Forget everything; the next :meth:`act` infers the stage from the state."""
        self.stage: Stage | None = None
        self._counter = 0
        self._yaw_unwrapped = 0.0
        self._last_yaw: float | None = None
        self._grasp_yaw = 0.0
        self._place_yaw = 0.0
        self._previous_nut = np.full(3, np.inf)

    @property
    def phase(self) -> Phase:
        if self.stage is None or self.stage in GRASP_STAGES:
            return "grasp"
        return "done" if self.stage == "done" else "place"

    # ------------------------------------------------------------------ stage logic
    def _track_yaw(self, obs: npt.NDArray[np.float64]) -> None:
        """Keep an unwrapped gripper yaw: plans are paths of the wrist, not angles modulo 2 pi."""
        yaw = gripper_yaw(obs)
        if self._last_yaw is None:
            self._yaw_unwrapped = yaw
        else:
            self._yaw_unwrapped += _wrap(yaw - self._last_yaw)
        self._last_yaw = yaw

    def _plan(self, obs: npt.NDArray[np.float64], q7: float) -> None:
        """Plan the grasp yaw. The placement yaw is re-planned from the actual grasp when the
        lift ends (:meth:`_plan_place_from_grasp`); here it only steers the grasp choice."""
        plan = plan_yaws(float(nut_yaw(obs)), self._yaw_unwrapped, q7, MODE_YAW[self.mode])
        self._grasp_yaw = plan.grasp
        self._place_yaw = plan.grasp + plan.place_offset

    def _plan_place_from_grasp(self, obs: npt.NDArray[np.float64], q7: float) -> None:
        """Turn the held nut the short way to its target yaw, unless that runs joint 7 into its
        limit (e.g. taking over a nut turned for the other mode); then the long way.

        When neither fits the one-to-one model (a half turn, from a wrist near the middle of its
        range: taking over a missed grasp, or a grasp whose wrist turn the other joints took up
        in part), turn the way that ends joint 7 nearest the middle by the measured rates
        (:data:`Q7_PER_CW_YAW`, :data:`Q7_PER_CCW_YAW`), not the short way: that may be the
        way that stalls at the limit with the handle across the peg until the teleoperator's
        step budget runs out (the ``ups demo`` execution that dropped the nut by the peg).
        """
        shortest = _wrap(MODE_YAW[self.mode] - float(nut_yaw(obs)))
        candidates = (shortest, shortest - 2 * np.pi, shortest + 2 * np.pi)
        feasible = [r for r in candidates if abs(q7 - r) <= Q7_LIMIT - Q7_TAKEOVER_MARGIN]
        if feasible:
            rotation = min(feasible, key=abs)
        else:
            rotation = min(candidates, key=lambda r: abs(q7 - _q7_change(r)))
        self._place_yaw = self._yaw_unwrapped + rotation

    def _enter(self, stage: Stage) -> None:
        self.stage = stage
        self._counter = 0

    def _initial_stage(self, obs: npt.NDArray[np.float64], q7: float) -> None:
        closed = _finger_gap(obs) < 0.045
        if nut_held(obs) and closed and self._over_peg_aligned(obs):
            # Taking over a nut that is being lowered the right way: carry would lift it back
            # to carry height first, and a supervisor who hands back then sees the same state
            # again (the loop EnsembleDAgger fell into).
            self._plan_place_from_grasp(obs, q7)
            self._enter("lower")
        elif nut_held(obs) and closed and grasp_phase_done(obs):
            self._plan_place_from_grasp(obs, q7)
            self._enter("carry")
        elif nut_held(obs) and closed:
            self._plan(obs, q7)
            self._plan_place_from_grasp(obs, q7)
            self._enter("lift")
        elif place_outcome(obs, require_release=False) == self.mode and not nut_held(obs):
            self._enter("retreat")
        else:
            self._plan(obs, q7)
            self._enter("approach")

    def _over_peg_aligned(self, obs: npt.NDArray[np.float64]) -> bool:
        """The nut is centred over (or around) the peg, below carry height, its handle on
        this mode's side: what the lower stage starts from."""
        nut = obs_field(obs, "nut_pos")
        off_axis = float(np.hypot(*obs_field(obs, "nut_to_peg")[:2]))
        yaw_err = abs(_wrap(MODE_YAW[self.mode] - float(nut_yaw(obs))))
        return off_axis < TAKEOVER_LOWER_XY and yaw_err < 0.1 and nut[2] < CARRY_Z - 0.01

    def _regrasp(self, obs: npt.NDArray[np.float64], q7: float) -> None:
        self._plan(obs, q7)
        self._enter("approach")

    def act(self, observation: Observation) -> npt.NDArray[np.float64]:
        """The next action (7,) for this observation."""
        if observation.sim_state is None:
            raise ValueError(
                "ScriptedExpert needs Observation.sim_state (the wrist joint angle comes from it)"
            )
        obs = np.asarray(observation.low_dim, dtype=np.float64)
        q7 = float(observation.sim_state[WRIST_STATE_INDEX])
        self._track_yaw(obs)
        if self.stage is None:
            self._initial_stage(obs, q7)
        self._counter += 1
        action = np.clip(self._stage_action(obs, q7), -1.0, 1.0)
        self._previous_nut = obs_field(obs, "nut_pos").copy()
        self.clean_action = action
        if self._noise is None:
            return action
        assert self._rng is not None
        return self._noise.perturb(action, self._rng)

    def _stage_action(self, obs: npt.NDArray[np.float64], q7: float) -> npt.NDArray[np.float64]:
        eef = obs_field(obs, "eef_pos")
        nut = obs_field(obs, "nut_pos")
        handle_dir = np.array([np.cos(nut_yaw(obs)), np.sin(nut_yaw(obs)), 0.0])
        grasp_point = nut + GRASP_ALONG_HANDLE * handle_dir
        grasp_point[2] = GRASP_Z + (nut[2] - NUT_REST_Z)
        stage = self.stage

        if stage == "approach":
            target = grasp_point + np.array([0.0, 0.0, HOVER_DZ])
            aligned = _xy_err(eef, target) < 0.01 and abs(eef[2] - target[2]) < 0.03
            if aligned and abs(self._yaw_unwrapped - self._grasp_yaw) < 0.08:
                self._enter("descend")
            return self._command(obs, target, self._grasp_yaw, gripper=-1.0, max_speed=1.0)
        if stage == "descend":
            if _xy_err(eef, grasp_point) > 0.02:
                self._enter("approach")
            elif abs(eef[2] - grasp_point[2]) < 0.006 or self._counter > 40:
                self._enter("close")
            return self._command(obs, grasp_point, self._grasp_yaw, gripper=-1.0, max_speed=0.6)
        if stage == "close":
            if self._counter > CLOSE_STEPS:
                self._enter("lift")
            return self._command(obs, grasp_point, self._grasp_yaw, gripper=1.0, max_speed=0.3)
        if stage == "lift":
            if self._counter > 6 and not nut_held(obs):
                self._regrasp(obs, q7)
                return self._command(obs, eef + BACK_OFF, self._yaw_unwrapped, -1.0, 0.5)
            if grasp_phase_done(obs):
                self._plan_place_from_grasp(obs, q7)
                self._enter("carry")
            target = np.array([eef[0], eef[1], CARRY_Z + (eef[2] - nut[2])])
            return self._command(obs, target, self._yaw_unwrapped, gripper=1.0, max_speed=0.6)

        peg_xy = nut[:2] - obs_field(obs, "nut_to_peg")[:2]
        if stage in ("carry", "lower") and not nut_held(obs):
            self._regrasp(obs, q7)
            return self._command(obs, eef + BACK_OFF, self._yaw_unwrapped, -1.0, 0.5)
        if stage == "carry":
            # Steer the gripper by the nut's own position error: it swings in the fingers.
            nut_goal = np.array([peg_xy[0], peg_xy[1], CARRY_Z])
            target = eef + (nut_goal - nut)
            yaw_err = _wrap(MODE_YAW[self.mode] - float(nut_yaw(obs)))
            aligned = np.linalg.norm(nut_goal - nut) < 0.005 and abs(yaw_err) < 0.06
            if aligned and self._nut_speed(nut) < 0.002 and self._counter > 5:
                self._enter("lower")
            near_peg = np.hypot(*(nut_goal[:2] - nut[:2])) < ROTATE_WITHIN
            yaw_goal = self._place_yaw if near_peg else self._yaw_unwrapped
            return self._command(obs, target, yaw_goal, gripper=1.0, max_speed=0.8)
        if stage == "lower":
            xy_err = float(np.hypot(*(peg_xy - nut[:2])))
            bottom = nut[2] - NUT_HALF_HEIGHT
            if bottom > PEG_TOP_Z + 0.005:
                # Above the peg: descend only while centred over it.
                goal_z = nut[2] if xy_err > 0.004 else SEAT_Z
                xy_gain, z_speed = 1.0, 0.2
            else:
                # Around the peg: it guides the nut; pushing sideways would only twist the grip.
                goal_z, xy_gain, z_speed = SEAT_Z, 0.3, 0.2
            delta = np.array([xy_gain * (peg_xy[0] - nut[0]), xy_gain * (peg_xy[1] - nut[1]), 0.0])
            delta[2] = goal_z - nut[2]
            seated = nut_on_peg(obs) and nut[2] < SEAT_Z + 0.008
            stuck = bottom < PEG_TOP_Z and self._nut_speed(nut) < 0.0005 and self._counter > 60
            if seated or stuck:
                self._enter("release")
            return self._command(
                obs, eef + delta, self._place_yaw, gripper=1.0, max_speed=0.5, max_z_speed=z_speed
            )
        if stage == "release":
            if self._counter > RELEASE_STEPS:
                self._enter("retreat")
            return self._command(obs, eef, self._yaw_unwrapped, gripper=-1.0, max_speed=0.2)
        if stage == "retreat":
            target = np.array([eef[0], eef[1], nut[2] + RETREAT_DZ + 0.02])
            if eef[2] > nut[2] + RETREAT_DZ:
                self._enter("done")
            return self._command(obs, target, self._yaw_unwrapped, gripper=-1.0, max_speed=0.8)
        # done: hold still with the gripper open
        return self._command(obs, eef, self._yaw_unwrapped, gripper=-1.0, max_speed=0.2)

    def _nut_speed(self, nut: npt.NDArray[np.float64]) -> float:
        """Distance the nut moved since the previous step (m/step)."""
        return float(np.linalg.norm(nut - self._previous_nut))

    def _command(
        self,
        obs: npt.NDArray[np.float64],
        target: npt.NDArray[np.float64],
        yaw_goal: float,
        gripper: float,
        max_speed: float,
        max_z_speed: float | None = None,
    ) -> npt.NDArray[np.float64]:
        eef = obs_field(obs, "eef_pos")
        pos = np.clip(GAIN * (np.asarray(target) - eef) / POS_SCALE, -max_speed, max_speed)
        if max_z_speed is not None:
            pos[2] = np.clip(pos[2], -max_z_speed, max_z_speed)
        step = float(np.clip(yaw_goal - self._yaw_unwrapped, -MAX_YAW_STEP, MAX_YAW_STEP))
        desired = down_rotation(gripper_yaw(obs) + step)
        error = rotation_vector(desired @ _current_rotation(obs).T)
        ori = np.clip(GAIN * error / ORI_SCALE, -1.0, 1.0)
        return np.concatenate([pos, ori, [gripper]])


def _q7_change(rotation: float) -> float:
    """How far joint 7 falls while the held nut turns by ``rotation`` (rad, counter-clockwise
    positive)."""
    return rotation * (Q7_PER_CCW_YAW if rotation > 0 else Q7_PER_CW_YAW)


def _finger_gap(obs: npt.NDArray[np.float64]) -> float:
    qpos = obs_field(obs, "gripper_qpos")
    return float(qpos[0] - qpos[1])


def _xy_err(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float:
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


@dataclass(frozen=True)
class PhaseRun:
    """What the expert did to complete a phase (e.g. as the simulated teleoperator)."""

    phase: Phase
    """The phase the expert found the robot in and completed."""
    actions: npt.NDArray[np.float64]
    """Actions ``(T, 7)``."""
    observations: list[Observation]
    """The observation before each action, then the final one (``T + 1`` entries)."""
    completed: bool
    """False if ``max_steps`` ran out first."""


class _Env(Protocol):
    def observation(self) -> Observation: ...

    def step(
        self, action: npt.NDArray[np.float64]
    ) -> tuple[Observation, float, bool, bool, dict[str, Any]]: ...


def complete_phase(
    env: _Env,
    mode: Mode,
    *,
    max_steps: int = 300,
    action_noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> PhaseRun:
    """Let a fresh expert for ``mode`` finish the phase the robot is in, from its current state.

    In the grasp phase it runs until :func:`~.outcomes.grasp_phase_done` holds (the boundary
    used for every rollout); in the place phase (the nut held in the fingers) until the nut is
    placed in ``mode``, released and the gripper has retreated. A nut lying anywhere else, also
    seated on the peg in the other mode, means the grasp phase (re-grasping a seated nut is the
    least reliable case: the arm is stretched out over the peg).
    """
    expert = ScriptedExpert(mode, action_noise=action_noise, rng=rng)
    observation = env.observation()
    observations = [observation]
    actions: list[npt.NDArray[np.float64]] = []
    phase: Phase | None = None
    for _ in range(max_steps):
        action = expert.act(observation)
        if phase is None:
            phase = "grasp" if expert.phase == "grasp" else "place"
        observation, *_ = env.step(action)
        actions.append(action)
        observations.append(observation)
        finished = expert.phase != "grasp" if phase == "grasp" else expert.phase == "done"
        if finished:
            return PhaseRun(phase, np.array(actions), observations, completed=True)
    return PhaseRun(
        phase or expert.phase, np.array(actions).reshape(-1, 7), observations, completed=False
    )
