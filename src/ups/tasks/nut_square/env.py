"""A gymnasium-style wrapper around robosuite's ``NutAssemblySquare`` (Panda, OSC_POSE, 20 Hz).

Why a wrapper rather than robosuite's own observations:

- speed: robosuite's observables are disabled (they are re-evaluated at every one of the 25
  physics sub-steps); the task's observation vector (:mod:`ups.tasks.nut_square.layout`) is read
  straight from MuJoCo once per control step, and no renderer exists unless cameras are asked for.
- exactness: robosuite's observations are computed from kinematics one physics sub-step stale,
  so an observation taken after restoring a state would differ from the one recorded when the
  state was saved. Here the kinematics are refreshed before reading, so the observation is a
  function of the state alone.
- exact replay: a saved state (:meth:`NutSquareEnv.get_state`) holds MuJoCo's full integration
  state (including the constraint solver's warm start) plus the controller state that robosuite
  keeps outside MuJoCo (the OSC's nullspace joint targets and the gripper's integrated command).
  Restoring it and executing the same actions reproduces the original continuation bit for bit.

Actions are robosuite's 7-D delta commands in [-1, 1]: position delta (x 0.05 m, world frame),
axis-angle orientation delta (x 0.5 rad, world frame), gripper (-1 open, +1 close). Actions
outside [-1, 1] are clipped, as robosuite does.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

# robosuite's rendering backend is chosen when it is first imported: default to EGL (CPU Mesa
# llvmpipe on machines without a GPU); MUJOCO_GL=osmesa also works (apt package libosmesa6).
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation
from ups.tasks.nut_square.conditions import DeploymentCondition, get_condition
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT, join_obs
from ups.tasks.nut_square.outcomes import grasp_succeeded, place_outcome

ENV_NAME = "NutAssemblySquare"
ROBOT = "Panda"
CONTROL_FREQ = 20
ACTION_DIM = 7
CAMERAS: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")
IMAGE_SIZE = 84
DEFAULT_MAX_STEPS = 400
"""Truncation horizon: the scripted expert needs about 150-170 steps; 400 leaves room for a
policy's hesitation and for re-grasps."""

_MJ_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
_GRIP_SITE = "gripper0_right_grip_site"
_HANDLE_SITE = "SquareNut_handle_site"
_NUT_BODY = "SquareNut_main"
_PEG_BODY = "peg1"
_GRIPPER_COMMAND = 2
"""robosuite's Panda gripper integrates its command per finger: [-c, +c], c in [-1, 1]."""


def image_key(camera: str) -> str:
    """Observation key of a camera's frames, as in robomimic datasets."""
    return f"{camera}_image"


def robosuite_kwargs() -> dict[str, Any]:
    """Keyword arguments of ``robosuite.make`` for this task (recorded in dataset metadata)."""
    from robosuite.controllers import load_composite_controller_config

    return {
        "robots": ROBOT,
        "controller_configs": load_composite_controller_config(controller=None, robot=ROBOT),
        "control_freq": CONTROL_FREQ,
        "has_renderer": False,
        "has_offscreen_renderer": False,
        "use_camera_obs": False,
        "reward_shaping": False,
        "hard_reset": False,
        "ignore_done": True,
        "horizon": 1_000_000,
    }


@dataclass(frozen=True)
class SimStateLayout:
    """Where the parts of :meth:`NutSquareEnv.get_state`'s vector sit.

    ``[ MuJoCo mjSTATE_INTEGRATION (mujoco) | OSC nullspace joint targets (arm_joints) |
    gripper command (gripper) ]``. ``qpos``/``qvel`` give the slices of MuJoCo's joint positions
    and velocities inside it (after the time entry), for readers that need a joint angle.
    """

    mujoco: int
    arm_joints: int
    gripper: int
    nq: int
    nv: int

    @property
    def size(self) -> int:
        return self.mujoco + self.arm_joints + self.gripper

    @property
    def qpos(self) -> slice:
        return slice(1, 1 + self.nq)

    @property
    def qvel(self) -> slice:
        return slice(1 + self.nq, 1 + self.nq + self.nv)

    @property
    def flat_size(self) -> int:
        """Length of robosuite's / robomimic's flattened state ``[time, qpos, qvel]``."""
        return 1 + self.nq + self.nv


class NutSquareEnv:
    """robosuite ``NutAssemblySquare`` with the task's observation vector and exact save/restore.

    ``reset(seed=...)`` reseeds robosuite's own generator (robot joint noise and nut placement),
    so an episode is a function of its seed whatever ran before it in this process.
    ``condition`` (:mod:`~ups.tasks.nut_square.conditions`) says where the nut may start; the
    default ``nominal`` is robosuite's own placement, untouched.
    """

    def __init__(
        self,
        *,
        cameras: bool | Sequence[str] = False,
        image_size: int = IMAGE_SIZE,
        max_steps: int = DEFAULT_MAX_STEPS,
        seed: int = 0,
        condition: str | DeploymentCondition = "nominal",
    ) -> None:
        import robosuite

        self.condition = get_condition(condition)
        if max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        if image_size <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        self.cameras: tuple[str, ...] = (
            CAMERAS if cameras is True else () if cameras is False else tuple(cameras)
        )
        self.image_size = image_size
        self.max_steps = max_steps
        self._rs = robosuite.make(ENV_NAME, seed=seed, **robosuite_kwargs())
        for name in list(self._rs._observables):
            self._rs.modify_observable(name, "enabled", False)
        self._model = self._rs.sim.model._model
        self._data = self._rs.sim.data._data
        model = self._rs.sim.model
        self._grip_site = model.site_name2id(_GRIP_SITE)
        self._handle_site = model.site_name2id(_HANDLE_SITE)
        self._nut_body = model.body_name2id(_NUT_BODY)
        self._peg_body = model.body_name2id(_PEG_BODY)
        robot = self._rs.robots[0]
        self._robot = robot
        self._gripper_qpos = np.array(robot._ref_gripper_joint_pos_indexes["right"])
        self._arm_qpos = np.array(robot._ref_joint_pos_indexes)
        self.state_layout = SimStateLayout(
            mujoco=mujoco.mj_stateSize(self._model, _MJ_STATE),
            arm_joints=len(self._arm_qpos),
            gripper=_GRIPPER_COMMAND,
            nq=self._model.nq,
            nv=self._model.nv,
        )
        self._elapsed = 0
        self._renderer_ready = False
        for camera in self.cameras:
            self._check_camera(camera)

    # ------------------------------------------------------------------ gymnasium interface
    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    @property
    def obs_dim(self) -> int:
        return OBS_DIM

    @property
    def robosuite_env(self) -> Any:
        """The wrapped robosuite environment (for rendering extras or inspection)."""
        return self._rs

    @property
    def elapsed_steps(self) -> int:
        return self._elapsed

    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[Observation, dict[str, Any]]:
        """Start an episode; with ``seed`` the initial state depends on the seed only."""
        if options:
            raise ValueError(f"NutSquareEnv.reset takes no options, got {dict(options)}")
        if seed is not None:
            # Reseed in place: robosuite's placement sampler holds a reference to this generator.
            self._rs.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self.condition.apply(self._rs)
        self._rs.reset()
        self._elapsed = 0
        obs = self.observation()
        return obs, self._info(obs.low_dim)

    def step(
        self, action: npt.NDArray[np.floating[Any]]
    ) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Execute one 20 Hz control step; ``terminated`` once the nut is placed and released."""
        self.apply(action)
        obs = self.observation()
        info = self._info(obs.low_dim)
        terminated = info["outcome"] != "failure"
        truncated = self._elapsed >= self.max_steps and not terminated
        return obs, float(terminated), terminated, truncated, info

    def apply(self, action: npt.NDArray[np.floating[Any]]) -> None:
        """Execute one control step without building an observation (the fast path)."""
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (ACTION_DIM,):
            raise ValueError(f"an action has shape ({ACTION_DIM},), got {act.shape}")
        if not np.all(np.isfinite(act)):
            raise ValueError(f"action contains non-finite values: {act}")
        self._rs.step(np.clip(act, -1.0, 1.0))
        self._elapsed += 1
        # robosuite leaves the kinematics one sub-step stale; make them match the state.
        mujoco.mj_kinematics(self._model, self._data)

    def close(self) -> None:
        self._rs.close()

    # ------------------------------------------------------------------ observations
    def low_dim(self) -> npt.NDArray[np.float64]:
        """The current observation vector (layout :data:`~.layout.OBS_LAYOUT`)."""
        data = self._data
        eef_pos = data.site_xpos[self._grip_site].copy()
        eef_rot = data.site_xmat[self._grip_site].reshape(3, 3)
        nut_pos = data.xpos[self._nut_body].copy()
        nut_rot = data.xmat[self._nut_body].reshape(3, 3)
        handle = data.site_xpos[self._handle_site]
        yaw = np.arctan2(nut_rot[1, 0], nut_rot[0, 0])
        return join_obs(
            {
                "eef_pos": eef_pos,
                "eef_rot6": np.concatenate([eef_rot[:, 0], eef_rot[:, 1]]),
                "gripper_qpos": data.qpos[self._gripper_qpos],
                "nut_pos": nut_pos,
                "nut_yaw": np.array([np.sin(yaw), np.cos(yaw)]),
                "nut_up": nut_rot[:, 2].copy(),
                "nut_to_eef": nut_pos - eef_pos,
                "handle_to_eef": handle - eef_pos,
                "nut_to_peg": nut_pos - data.xpos[self._peg_body],
            }
        )

    def observation(self) -> Observation:
        images = {image_key(cam): self.render(cam) for cam in self.cameras}
        return Observation(low_dim=self.low_dim(), sim_state=self.get_state(), images=images)

    def arm_joint_positions(self) -> npt.NDArray[np.float64]:
        return np.array(self._data.qpos[self._arm_qpos])

    def _info(self, low_dim: npt.NDArray[np.float64]) -> dict[str, Any]:
        return {
            "outcome": place_outcome(low_dim),
            "grasped": grasp_succeeded(low_dim),
            "robosuite_success": bool(self._rs._check_success()),
            "elapsed_steps": self._elapsed,
        }

    # ------------------------------------------------------------------ save / restore
    def _controllers(self) -> tuple[Any, Any]:
        parts = self._robot.composite_controller.part_controllers
        return parts["right"], self._robot.gripper["right"]

    def get_state(self) -> npt.NDArray[np.float64]:
        """The exact simulator state (see :class:`SimStateLayout`)."""
        mj_state = np.empty(self.state_layout.mujoco)
        mujoco.mj_getState(self._model, self._data, mj_state, _MJ_STATE)
        arm, gripper = self._controllers()
        # Right after a reset robosuite holds a single 0 here; it broadcasts like [0, 0].
        command = np.broadcast_to(gripper.current_action, (_GRIPPER_COMMAND,))
        return np.concatenate([mj_state, arm.initial_joint, command])

    def flat_state(self) -> npt.NDArray[np.float64]:
        """robosuite's flattened ``[time, qpos, qvel]`` (the ``states`` of robomimic datasets)."""
        return np.asarray(self._rs.sim.get_state().flatten())

    def set_state(self, state: npt.NDArray[np.float64]) -> Observation:
        """Restore a state (see :meth:`restore`) and return its observation."""
        self.restore(state)
        return self.observation()

    def restore(self, state: npt.NDArray[np.float64]) -> None:
        """Restore a state from :meth:`get_state` (exact) or a robomimic ``states`` row.

        A robomimic row ``[time, qpos, qvel]`` carries no controller state: the OSC's nullspace
        targets are then set to the current arm joints and the gripper command to "closed" if the
        fingers are nearly shut, "open" otherwise, so replays from such rows are close but not
        exact.
        """
        state = np.asarray(state, dtype=np.float64)
        if not np.all(np.isfinite(state)):
            raise ValueError("the state to restore contains non-finite values")
        layout = self.state_layout
        arm, gripper = self._controllers()
        if state.shape == (layout.size,):
            mujoco.mj_setState(self._model, self._data, state[: layout.mujoco], _MJ_STATE)
            mujoco.mj_forward(self._model, self._data)
            arm_joints = state[layout.mujoco : layout.mujoco + layout.arm_joints]
            command = state[layout.mujoco + layout.arm_joints :]
        elif state.shape == (layout.flat_size,):
            self._rs.sim.set_state_from_flattened(state)
            mujoco.mj_forward(self._model, self._data)
            arm_joints = self.arm_joint_positions()
            opening = float(np.sum(np.abs(self._data.qpos[self._gripper_qpos])))
            closed = 1.0 if opening < 0.06 else -1.0
            command = np.array([-closed, closed])
        else:
            raise ValueError(
                f"a nut_square state has length {layout.size} (NutSquareEnv.get_state) or "
                f"{layout.flat_size} (robomimic [time, qpos, qvel]), got shape {state.shape}"
            )
        self._robot.composite_controller.update_state()
        arm.update_initial_joints(arm_joints)
        self._robot.composite_controller.reset()
        gripper.current_action = np.array(command, dtype=np.float64)
        # Mirror the controllers' bookkeeping right after a normal step.
        for controller in self._robot.composite_controller.part_controllers.values():
            controller.new_update = True

    def observe_flat_state(self, flat_state: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Observation vector of a robosuite ``[time, qpos, qvel]`` row, without touching the
        controllers (a pure kinematics computation; the simulator is left in that pose)."""
        layout = self.state_layout
        row = np.asarray(flat_state, dtype=np.float64)
        if row.shape != (layout.flat_size,):
            raise ValueError(
                f"a robosuite flattened state has length {layout.flat_size}, got {row.shape}"
            )
        self._data.qpos[:] = row[layout.qpos]
        self._data.qvel[:] = row[layout.qvel]
        mujoco.mj_kinematics(self._model, self._data)
        return self.low_dim()

    # ------------------------------------------------------------------ rendering
    def _check_camera(self, camera: str) -> None:
        names = [self._rs.sim.model.camera_id2name(i) for i in range(self._model.ncam)]
        if camera not in names:
            raise ValueError(f"unknown camera '{camera}' (cameras: {', '.join(names)})")

    def _ensure_renderer(self) -> None:
        if self._renderer_ready:
            return
        from robosuite.utils.binding_utils import MjRenderContextOffscreen

        # The nut's mirror-like material costs most of the rendering time; without reflections
        # and multisampling frames are 3-4x faster and differ by well under one grey level.
        self._model.mat_reflectance[:] = 0.0
        self._model.vis.quality.offsamples = 0
        try:
            MjRenderContextOffscreen(self._rs.sim, device_id=-1)
        except Exception as error:  # the GL backend's own exception types vary
            backend = os.environ.get("MUJOCO_GL", "")
            raise RuntimeError(
                f"could not create an off-screen MuJoCo renderer with MUJOCO_GL={backend!r}: "
                f"{error}. Install EGL (apt-get install libegl1 libopengl0) or set "
                "MUJOCO_GL=osmesa with libosmesa6 installed, before importing robosuite."
            ) from error
        self._renderer_ready = True

    def render(self, camera: str = "agentview", size: int | None = None) -> npt.NDArray[np.uint8]:
        """An RGB frame ``(size, size, 3)`` uint8 of the current state, top row first."""
        self._check_camera(camera)
        self._ensure_renderer()
        side = self.image_size if size is None else size
        frame = self._rs.sim.render(width=side, height=side, camera_name=camera)
        return np.ascontiguousarray(frame[::-1])


def layout_description() -> str:
    """One line per field of the observation vector, for CLI help and reports."""
    lines = []
    start = 0
    for key, size in OBS_LAYOUT:
        lines.append(f"[{start}:{start + size}] {key}")
        start += size
    return "\n".join(lines)
