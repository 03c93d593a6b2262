"""The configurations the shipped NutAssemblySquare policy was trained with.

``ups task nut-square train-policy`` uses these by default, so rerunning it on the default
demonstrations with one torch thread reproduces the shipped weights byte for byte.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields, is_dataclass, replace
from typing import Any, TypeVar

from ups.policies.denoisers import DenoiserConfig
from ups.policies.diffusion import DiffusionPolicyConfig
from ups.policies.training import TrainConfig
from ups.tasks.nut_square.env import ACTION_DIM
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT

T = TypeVar("T")

NUT_SQUARE_POLICY = DiffusionPolicyConfig(
    obs_dim=OBS_DIM,
    action_dim=ACTION_DIM,
    obs_horizon=2,
    prediction_horizon=16,
    # Measured over 100 episodes on the default (DART) demos: 8 -> 66-72%, 4 -> 94-96%,
    # 2 -> 95%. Four keeps the corrections of the last centimetres and half the calls of 2.
    action_horizon=4,
    train_diffusion_steps=100,
    inference_steps=10,
    prediction_type="sample",
    denoiser=DenoiserConfig(kind="mlp", mlp_hidden=(512, 512, 512)),
    obs_keys=tuple(key for key, _ in OBS_LAYOUT),
)

NUT_SQUARE_POLICY_TRAINING = TrainConfig(
    steps=8_000,
    batch_size=256,
    learning_rate=1e-3,
    weight_decay=1e-6,
    warmup_steps=500,
    seed=0,
    checkpoint_every=1_000,
)


def with_overrides(config: T, overrides: Mapping[str, Any]) -> T:
    """A copy of the dataclass ``config`` with (nested) fields replaced from a JSON mapping.

    Unknown field names raise, naming the valid ones, so a typo in a config file is not
    silently ignored; lists become tuples where the default is a tuple.
    """
    known = {f.name: f for f in fields(config)}  # type: ignore[arg-type]
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in known:
            raise KeyError(
                f"{type(config).__name__} has no field '{name}' (fields: {', '.join(known)})"
            )
        current = getattr(config, name)
        if is_dataclass(current) and isinstance(value, Mapping):
            changes[name] = with_overrides(current, value)
        elif isinstance(current, tuple) and isinstance(value, list):
            changes[name] = tuple(value)
        else:
            changes[name] = value
    return replace(config, **changes)  # type: ignore[type-var]
