"""Intervention data: what the residual policy will learn from.

While the human is in control, the base policy keeps running on the real observations without
its actions being executed (paper, Appendix E), so every step pairs the observation, the action
the base policy would have taken, the human's action and an intervention flag. The residual
policy learns ``human - base`` where the flag is set, and the gate learns the flag.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation, Policy, adjusted


@dataclass(frozen=True)
class InterventionRecord:
    execution_id: str
    phase: str
    observations: npt.NDArray[np.floating[Any]]
    """``(T, D)``: the observation before each step."""
    base_actions: npt.NDArray[np.floating[Any]]
    """``(T, A)``: what the base policy would have done."""
    human_actions: npt.NDArray[np.floating[Any]]
    """``(T, A)``: what the human did (and the robot executed)."""
    flags: npt.NDArray[np.bool_]
    """``(T,)`` bool: whether the human was in control at that step."""
    monitored: bool = True
    """Whether an intervention could have happened at every step: a person watched (a
    supervised or teleoperated phase, HG-DAgger) or a trigger was checked (EnsembleDAgger).
    Only then is a clear flag a decision not to intervene. A phase the robot executed on its
    own because the prediction set was one option had nobody watching: its clear flags say
    nobody was asked, not that nobody would have stepped in, so the gate does not learn from
    it (the residual, which learns from flagged steps only, is unaffected)."""

    def __post_init__(self) -> None:
        t = self.observations.shape[0]
        shapes = {
            "base_actions": self.base_actions.shape[0],
            "human_actions": self.human_actions.shape[0],
            "flags": self.flags.shape[0],
        }
        wrong = {name: n for name, n in shapes.items() if n != t}
        if wrong:
            raise ValueError(f"intervention arrays disagree on length {t}: {wrong}")

    @property
    def steps(self) -> int:
        return int(self.flags.sum())

    def save(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            execution_id=self.execution_id,
            phase=self.phase,
            observations=self.observations,
            base_actions=self.base_actions,
            human_actions=self.human_actions,
            flags=self.flags,
            monitored=self.monitored,
        )
        return path

    @classmethod
    def load(cls, path: Path) -> InterventionRecord:
        with np.load(path) as data:
            return cls(
                execution_id=str(data["execution_id"]),
                phase=str(data["phase"]),
                observations=data["observations"],
                base_actions=data["base_actions"],
                human_actions=data["human_actions"],
                flags=data["flags"].astype(bool),
                # records written before the field existed were all learned from as monitored
                monitored=bool(data["monitored"]) if "monitored" in data.files else True,
            )


def shadow_base_actions(
    policy: Policy,
    history: list[Observation],
    observations: list[Observation],
    generator: np.random.Generator,
) -> npt.NDArray[np.floating[Any]]:
    """The actions the base policy would have taken at each of ``observations``.

    ``history`` holds the real observations strictly before the first of ``observations``.

    The policy runs as it would on the robot: it samples a chunk every ``action_horizon`` steps
    from the latest ``obs_horizon`` real observations and plays it out. Because its actions are
    not executed they do not change what it sees, so all chunks are drawn in one batched call.
    """
    if not observations:
        return np.zeros((0, 0))
    to, ha = policy.obs_horizon, policy.action_horizon
    seen = [*history, *observations]
    offset = len(history)
    starts = list(range(0, len(observations), ha))
    windows = []
    for start in starts:
        end = offset + start + 1
        window = seen[max(0, end - to) : end]
        window = [window[0]] * (to - len(window)) + window
        windows.append(np.stack([o.low_dim for o in window]))
    chunks = policy.sample(np.stack(windows), 1, generator)[:, 0]
    planned = np.concatenate(list(chunks), axis=0)[: len(observations)]
    return np.asarray(adjusted(policy, np.stack([o.low_dim for o in observations]), planned))
