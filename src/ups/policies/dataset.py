"""Trajectories from robomimic-layout HDF5 files, and the windows policies train on.

A robomimic dataset stores each trajectory as ``data/<demo>/{actions, states, obs/<key>}``.
Policies and world models consume one flat low-dimensional vector per step, so the loader
concatenates the observation keys in the order of the task's layout; a real robomimic file with
the same keys loads the same way.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

ObsLayout = Sequence[tuple[str, int]]
"""Ordered ``(observation key, size)`` pairs that make up the flat low-dim vector."""


@dataclass(frozen=True)
class Trajectory:
    """One episode: ``observations[t]`` is seen before ``actions[t]`` is taken."""

    name: str
    observations: npt.NDArray[np.float32]
    """Shape ``(L, D)``."""
    actions: npt.NDArray[np.float32]
    """Shape ``(L, A)``."""
    attrs: dict[str, Any] = field(default_factory=dict)
    states: npt.NDArray[np.float64] | None = None
    """Simulator states before each action, when loaded with ``with_states``."""

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def _demo_order(name: str) -> tuple[int, str]:
    match = re.search(r"(\d+)$", name)
    return (int(match.group(1)) if match else -1, name)


EXECUTED_ACTIONS = "executed_actions"
"""Dataset of a DART-style demo holding the perturbed actions that were actually executed (its
``actions`` are the expert's labels)."""


def load_trajectories(
    path: Path | str,
    layout: ObsLayout,
    *,
    limit: int | None = None,
    with_states: bool = False,
    executed_actions: bool = False,
) -> list[Trajectory]:
    """Read the trajectories of a robomimic HDF5 file in demo order (demo_0, demo_1, ...).

    A policy learns the ``actions`` (for DART demos: the expert's labels). A dynamics model
    must see what was executed instead: with ``executed_actions`` a trajectory that has an
    ``executed_actions`` dataset gives those, the others their ``actions`` (which were executed).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"no dataset at {path}: generate it first (a task's demos or rollouts command)"
        )
    trajectories = []
    with h5py.File(path, "r") as handle:
        if "data" not in handle:
            raise ValueError(f"{path} is not a robomimic dataset: it has no 'data' group")
        names = sorted(handle["data"].keys(), key=_demo_order)
        for name in names[:limit]:
            group = handle["data"][name]
            parts = []
            for key, size in layout:
                if key not in group["obs"]:
                    raise KeyError(
                        f"{path}:data/{name}/obs has no '{key}' (it has {sorted(group['obs'])}); "
                        "the dataset was written with another observation layout"
                    )
                part = np.asarray(group["obs"][key], dtype=np.float32).reshape(
                    len(group["actions"]), -1
                )
                if part.shape[1] != size:
                    raise ValueError(
                        f"{path}:data/{name}/obs/{key} has size {part.shape[1]}, layout says {size}"
                    )
                parts.append(part)
            attrs = {key: _plain(value) for key, value in group.attrs.items()}
            action_key = (
                EXECUTED_ACTIONS if executed_actions and EXECUTED_ACTIONS in group else "actions"
            )
            trajectories.append(
                Trajectory(
                    name=name,
                    observations=np.concatenate(parts, axis=1),
                    actions=np.asarray(group[action_key], dtype=np.float32),
                    attrs=attrs,
                    states=_states(group, path, name) if with_states else None,
                )
            )
    if not trajectories:
        raise ValueError(f"{path} holds no trajectories")
    return trajectories


def _states(group: Any, path: Path, name: str) -> npt.NDArray[np.float64]:
    if "states" not in group:
        raise KeyError(f"{path}:data/{name} has no 'states' dataset")
    return np.asarray(group["states"])


def append_trajectory(
    path: Path | str,
    layout: ObsLayout,
    observations: npt.NDArray[np.floating[Any]],
    actions: npt.NDArray[np.floating[Any]],
    *,
    states: npt.NDArray[np.float64] | None = None,
    attrs: dict[str, Any] | None = None,
) -> str:
    """Append one trajectory as the next ``data/demo_N`` group; returns the group's name.

    The file is flushed and closed after each trajectory, so a job that appends rollouts as
    they finish loses at most the one in progress when it is interrupted.
    """
    observations = np.asarray(observations, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32)
    width = sum(size for _, size in layout)
    if observations.ndim != 2 or observations.shape[1] != width:
        raise ValueError(
            f"observations must have shape (L, {width}) for this layout, got {observations.shape}"
        )
    if actions.ndim != 2 or actions.shape[0] != observations.shape[0]:
        raise ValueError(
            f"actions must have shape ({observations.shape[0]}, A), got {actions.shape}"
        )
    with h5py.File(path, "a") as handle:
        data = handle.require_group("data")
        name = f"demo_{len(data)}"
        group = data.create_group(name)
        group.create_dataset("actions", data=actions)
        if states is not None:
            group.create_dataset("states", data=np.asarray(states))
        obs_group = group.create_group("obs")
        column = 0
        for key, size in layout:
            obs_group.create_dataset(key, data=observations[:, column : column + size])
            column += size
        group.attrs["num_samples"] = observations.shape[0]
        for key, value in (attrs or {}).items():
            group.attrs[key] = value
        data.attrs["total"] = int(data.attrs.get("total", 0)) + observations.shape[0]
    return name


def _plain(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


@dataclass(frozen=True)
class ChunkWindows:
    """Every (observation history, action chunk) training pair of a set of trajectories.

    For each step ``t`` the history is observations ``t-To+1 .. t`` and the chunk is actions
    ``t-To+1 .. t-To+Hp``; indices outside the episode repeat its first or last entry, as in
    diffusion_policy's sequence sampler, so the policy also learns to start and to hold still.
    """

    observations: npt.NDArray[np.float32]
    """Shape ``(N, To, D)``."""
    actions: npt.NDArray[np.float32]
    """Shape ``(N, Hp, A)``."""

    @classmethod
    def from_trajectories(
        cls, trajectories: Sequence[Trajectory], obs_horizon: int, prediction_horizon: int
    ) -> ChunkWindows:
        obs_windows, action_windows = [], []
        for trajectory in trajectories:
            length = len(trajectory)
            anchors = np.arange(length)
            obs_index = anchors[:, None] + np.arange(-obs_horizon + 1, 1)[None, :]
            act_index = (
                anchors[:, None]
                + np.arange(-obs_horizon + 1, prediction_horizon - obs_horizon + 1)[None, :]
            )
            obs_windows.append(trajectory.observations[np.clip(obs_index, 0, length - 1)])
            action_windows.append(trajectory.actions[np.clip(act_index, 0, length - 1)])
        return cls(np.concatenate(obs_windows), np.concatenate(action_windows))

    def __len__(self) -> int:
        return int(self.observations.shape[0])
