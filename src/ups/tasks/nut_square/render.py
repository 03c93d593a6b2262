"""A picture of an outcome described only by an observation vector (real or imagined).

A learned world model imagines observation vectors, not images; to show a person what each
option means, the nut is put where the vector says, the arm is posed (by inverse kinematics) so
the grip site matches the vector's gripper pose, the fingers are opened as the vector says, and
the agentview camera renders the scene. Nothing is simulated forward: the picture shows the pose,
physically plausible or not.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from ups.tasks.base import Renderer
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.layout import OBS_DIM, split_obs

IK_ITERATIONS = 200
IK_DAMPING = 0.05
IK_TOLERANCE = 1e-4


def _yaw_quat(yaw: float, up: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """MuJoCo (w, x, y, z) quaternion of a body with z axis ``up`` and heading ``yaw``."""
    z = up / max(float(np.linalg.norm(up)), 1e-9)
    heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    x = heading - np.dot(heading, z) * z
    if np.linalg.norm(x) < 1e-6:  # the nut stands on its edge along its heading
        x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    rot = np.stack([x, np.cross(z, x), z], axis=1)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    return quat


class OutcomeRenderer(Renderer):
    """Renders observation vectors with a private simulator (created once, reused)."""

    def __init__(self, size: int = 128, camera: str = "agentview") -> None:
        self.size = size
        self.camera = camera
        self._env = NutSquareEnv()
        self._env.reset(seed=0)
        rs = self._env.robosuite_env
        model = rs.sim.model
        self._model = model._model
        self._data = rs.sim.data._data
        robot = rs.robots[0]
        self._arm_qpos = np.array(robot._ref_joint_pos_indexes)
        self._arm_dofs = np.array(robot._ref_joint_vel_indexes)
        self._gripper_qpos = np.array(robot._ref_gripper_joint_pos_indexes["right"])
        self._nut_qpos = model.get_joint_qpos_addr(rs.nuts[0].joints[0])[0]
        self._grip_site = model.site_name2id("gripper0_right_grip_site")
        self._rest_arm = self._data.qpos[self._arm_qpos].copy()
        self._limits = self._model.jnt_range[robot._ref_joint_indexes]
        # The first frame creates the GL context (about 0.8 s): pay it here, not per picture.
        self._env.render(self.camera, self.size)

    def _solve_arm(
        self, position: npt.NDArray[np.float64], rotation: npt.NDArray[np.float64]
    ) -> None:
        """Damped least-squares IK of the grip-site pose, from the robot's rest posture."""
        data, model = self._data, self._model
        data.qpos[self._arm_qpos] = self._rest_arm
        jac_pos = np.zeros((3, model.nv))
        jac_rot = np.zeros((3, model.nv))
        for _ in range(IK_ITERATIONS):
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            current = data.site_xmat[self._grip_site].reshape(3, 3)
            pos_err = position - data.site_xpos[self._grip_site]
            rot_err = np.empty(3)
            quat_goal, quat_now = np.empty(4), np.empty(4)
            mujoco.mju_mat2Quat(quat_goal, rotation.reshape(-1))
            mujoco.mju_mat2Quat(quat_now, current.reshape(-1))
            mujoco.mju_subQuat(rot_err, quat_goal, quat_now)
            # subQuat gives the rotation in the current site frame; the Jacobian is in world.
            error = np.concatenate([pos_err, current @ rot_err])
            if np.linalg.norm(error) < IK_TOLERANCE:
                break
            mujoco.mj_jacSite(model, data, jac_pos, jac_rot, self._grip_site)
            jac = np.vstack([jac_pos, jac_rot])[:, self._arm_dofs]
            step = jac.T @ np.linalg.solve(jac @ jac.T + IK_DAMPING**2 * np.eye(6), error)
            qpos = data.qpos[self._arm_qpos] + step
            data.qpos[self._arm_qpos] = np.clip(qpos, self._limits[:, 0], self._limits[:, 1])

    def pose(self, low_dim: npt.NDArray[np.floating[Any]]) -> None:
        """Put the scene into the pose an observation vector describes."""
        obs = np.asarray(low_dim, dtype=np.float64)
        if obs.shape != (OBS_DIM,):
            raise ValueError(f"render one observation vector of length {OBS_DIM}, got {obs.shape}")
        fields = split_obs(obs)
        rot6 = fields["eef_rot6"]
        x_axis = rot6[:3] / max(float(np.linalg.norm(rot6[:3])), 1e-9)
        y_axis = rot6[3:] - np.dot(rot6[3:], x_axis) * x_axis
        y_axis /= max(np.linalg.norm(y_axis), 1e-9)
        rotation = np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=1)
        self._solve_arm(fields["eef_pos"], rotation)
        data = self._data
        data.qpos[self._gripper_qpos] = fields["gripper_qpos"]
        sin_yaw, cos_yaw = fields["nut_yaw"]
        nut = slice(self._nut_qpos, self._nut_qpos + 7)
        quat = _yaw_quat(float(np.arctan2(sin_yaw, cos_yaw)), fields["nut_up"])
        data.qpos[nut] = np.concatenate([fields["nut_pos"], quat])
        data.qvel[:] = 0.0
        mujoco.mj_forward(self._model, data)

    def render(self, low_dim: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.uint8]:
        """RGB image ``(size, size, 3)`` uint8 of the pose described by ``low_dim``."""
        self.pose(low_dim)
        return self._env.render(self.camera, self.size)

    def close(self) -> None:
        self._env.close()


def render_outcome(
    low_dim_obs: npt.NDArray[np.floating[Any]],
    size: int = 128,
    renderer: OutcomeRenderer | None = None,
) -> npt.NDArray[np.uint8]:
    """Agentview picture ``(size, size, 3)`` uint8 of an observation vector.

    Pass a ``renderer`` to draw many pictures: creating one builds a simulator (about 2 s).
    """
    if renderer is None:
        renderer = OutcomeRenderer(size=size)
        try:
            return renderer.render(low_dim_obs)
        finally:
            renderer.close()
    if renderer.size != size:
        raise ValueError(f"the renderer draws {renderer.size}px images, {size}px were asked for")
    return renderer.render(low_dim_obs)
