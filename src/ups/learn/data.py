"""Intervention records as training data for the residual policy and the gate.

The residual learns the human's correction only where the human was in control (flag set);
the gate learns the flag itself, so it needs steps of both kinds: the robot's own steps
(flag clear, recorded with the executed action as both base and human action) as well as the
intervened ones, but only from monitored records (``InterventionRecord.monitored``), where a
clear flag is somebody's decision that the robot was doing fine. A phase UPS executed without
asking anyone is not: learning "no intervention" from it would teach the gate to stay quiet
exactly where the verifier was wrong.

Validation is split by record, never by step: neighbouring steps of one trajectory are nearly
identical, and a split inside a trajectory would validate on copies of the training data.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.steer.interventions import InterventionRecord


def load_records(directory: Path) -> list[InterventionRecord]:
    """Every record (``*.npz``, as :meth:`InterventionRecord.save` writes them) under
    ``directory``, in path order so that the data, and what is trained on it, do not depend on
    the file system's listing order."""
    if not directory.is_dir():
        raise FileNotFoundError(
            f"{directory} is not a folder: point to the folder of intervention records (*.npz)"
        )
    paths = sorted(directory.rglob("*.npz"))
    if not paths:
        raise FileNotFoundError(
            f"{directory} holds no intervention records (*.npz): record interventions with "
            "the steering loop (ups bench sim, ups demo) or InterventionRecord.save"
        )
    return [InterventionRecord.load(path) for path in paths]


@dataclass(frozen=True)
class CorrectionData:
    """Steps of several records, flattened: what the residual and the gate train on."""

    observations: npt.NDArray[np.float32]
    """``(N, D)``"""
    base_actions: npt.NDArray[np.float32]
    """``(N, A)``"""
    human_actions: npt.NDArray[np.float32]
    """``(N, A)``"""
    flags: npt.NDArray[np.bool_]
    """``(N,)``"""
    groups: npt.NDArray[np.int64]
    """``(N,)``: index of the record each step came from."""
    monitored: npt.NDArray[np.bool_]
    """``(N,)``: whether the step's record was monitored (its flag is a decision)."""

    @classmethod
    def from_records(cls, records: Sequence[InterventionRecord]) -> CorrectionData:
        if not records:
            raise ValueError("no intervention records to learn from")
        dims = {(r.observations.shape[1], r.base_actions.shape[1]) for r in records if len(r.flags)}
        if len(dims) > 1:
            raise ValueError(
                f"the records disagree on (observation, action) sizes {sorted(dims)}: they "
                "come from different tasks or robots; learn from one at a time"
            )
        kept = [r for r in records if len(r.flags)]
        if not kept:
            raise ValueError("every intervention record is empty (no steps)")
        return cls(
            observations=np.concatenate([r.observations for r in kept]).astype(np.float32),
            base_actions=np.concatenate([r.base_actions for r in kept]).astype(np.float32),
            human_actions=np.concatenate([r.human_actions for r in kept]).astype(np.float32),
            flags=np.concatenate([r.flags for r in kept]).astype(bool),
            groups=np.concatenate([np.full(len(r.flags), i) for i, r in enumerate(kept)]),
            monitored=np.concatenate([np.full(len(r.flags), r.monitored) for r in kept]),
        )

    def __len__(self) -> int:
        return int(self.flags.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.base_actions.shape[1])

    @property
    def deltas(self) -> npt.NDArray[np.float32]:
        """What the residual predicts: the human's action minus the base policy's."""
        delta: npt.NDArray[np.float32] = self.human_actions - self.base_actions
        return delta

    @property
    def n_records(self) -> int:
        return int(np.unique(self.groups).shape[0])

    def sha256(self) -> str:
        """A fingerprint of the data, for the manifest of every model trained on it."""
        digest = hashlib.sha256()
        for array in (
            self.observations,
            self.base_actions,
            self.human_actions,
            self.flags,
            self.monitored,
        ):
            digest.update(str(array.shape).encode())
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()

    def select(self, mask: npt.NDArray[np.bool_]) -> CorrectionData:
        return CorrectionData(
            self.observations[mask],
            self.base_actions[mask],
            self.human_actions[mask],
            self.flags[mask],
            self.groups[mask],
            self.monitored[mask],
        )

    def gate_steps(self, unmonitored: bool = False) -> CorrectionData:
        """The steps the gate learns from and is judged on: those of monitored records, or
        every step with ``unmonitored``."""
        return self if unmonitored else self.select(self.monitored)

    def split(self, validation_fraction: float, seed: int) -> tuple[CorrectionData, CorrectionData]:
        """(training, validation) with whole records on each side, drawn by ``seed``.

        Records with interventions and records without are split separately (each side gets
        ``round(fraction x n)`` of a kind, at least one when there are two or more, and
        training keeps at least one), so that both the residual, which learns from the first
        kind only, and the gate, which needs both, have something to validate on."""
        rng = np.random.default_rng(seed)
        intervened = {int(g) for g in np.unique(self.groups[self.flags])}
        held_out: list[int] = []
        for kind in (True, False):
            records = [int(g) for g in np.unique(self.groups) if (int(g) in intervened) is kind]
            if len(records) < 2:
                continue
            n = min(max(1, round(validation_fraction * len(records))), len(records) - 1)
            held_out += [int(g) for g in rng.choice(records, n, replace=False)]
        if not any(g in intervened for g in held_out):
            raise ValueError(
                f"a validation split needs at least 2 records with interventions, got "
                f"{len(intervened)}: record more interventions"
            )
        validation = np.isin(self.groups, held_out)
        return self.select(~validation), self.select(validation)


def describe(data: CorrectionData) -> dict[str, Any]:
    """What a manifest says about the data a model was trained on."""
    return {
        "sha256": data.sha256(),
        "records": data.n_records,
        "steps": len(data),
        "intervention_steps": int(data.flags.sum()),
        "obs_dim": data.obs_dim,
        "action_dim": data.action_dim,
    }
