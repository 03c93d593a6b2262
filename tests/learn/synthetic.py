"""Intervention records with a known correction, shared by the learn tests.

The human takes over where the first observation coordinate exceeds ``GATE_AT`` and then acts
``base + correction(obs)``; elsewhere the robot's action stands. A residual and a gate that
learned from such records can be checked against these two functions on fresh states.
"""

from __future__ import annotations

import numpy as np

from ups.learn.networks import CorrectionNetworkConfig
from ups.learn.training import LearnConfig
from ups.steer.interventions import InterventionRecord

OBS_DIM, ACTION_DIM = 3, 2
GATE_AT = 0.2


def correction(obs: np.ndarray) -> np.ndarray:
    return np.stack([0.5 * obs[:, 1], np.full(len(obs), -0.3)], axis=1)


def intervened(obs: np.ndarray) -> np.ndarray:
    return obs[:, 0] > GATE_AT


def steps(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    obs = rng.uniform(-1, 1, (n, OBS_DIM)).astype(np.float32)
    base = rng.uniform(-1, 1, (n, ACTION_DIM)).astype(np.float32)
    return obs, base


def records(n_records: int, length: int, seed: int) -> list[InterventionRecord]:
    rng = np.random.default_rng(seed)
    result = []
    for i in range(n_records):
        obs, base = steps(length, rng)
        flags = intervened(obs)
        human = base + np.where(flags[:, None], correction(obs), 0.0)
        result.append(InterventionRecord(f"run/{i:03d}", "phase", obs, base, human, flags))
    return result


TINY = LearnConfig(
    batch_size=64,
    learning_rate=3e-3,
    iterations=1500,
    validate_every=100,
    patience=5,
    network=CorrectionNetworkConfig(
        obs_encoder=(64,), action_encoder=32, predictor=(64, 64), dropout=0.1
    ),
)
"""Small enough to learn the synthetic correction in a few seconds."""
