"""The recipes the shipped square-nut models were trained with.

``ups task nut-square train-policy`` and ``train-world-model`` use these by default, so
rerunning them on the default data with one torch thread reproduces the shipped weights byte for
byte.
"""

from __future__ import annotations

from ups.policies.denoisers import DenoiserConfig
from ups.policies.diffusion import DiffusionPolicyConfig
from ups.policies.training import TrainConfig
from ups.tasks.nut_square.env import ACTION_DIM
from ups.tasks.nut_square.layout import (
    NUT_POSITION_TIES,
    OBS_DIM,
    OBS_LAYOUT,
    tied_dimensions,
    unit_vector_dimensions,
)
from ups.world_models.ensemble import EnsembleWorldModelConfig

POLICY = DiffusionPolicyConfig(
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

POLICY_TRAINING = TrainConfig(
    steps=8_000,
    batch_size=256,
    learning_rate=1e-3,
    weight_decay=1e-6,
    warmup_steps=500,
    seed=0,
    checkpoint_every=1_000,
)

WORLD_MODEL = EnsembleWorldModelConfig(
    obs_dim=OBS_DIM,
    action_dim=ACTION_DIM,
    members=5,
    hidden_dim=256,
    layers=3,
    linear_path=True,
    obs_keys=tuple(key for key, _ in OBS_LAYOUT),
    # The imagined nut stays where the layout says it is relative to the gripper and the peg,
    # and its rotations stay rotations (README, world-model ablation).
    tied_changes=tied_dimensions(NUT_POSITION_TIES),
    unit_vectors=unit_vector_dimensions(),
)

WORLD_MODEL_TRAINING = TrainConfig(
    steps=6_000,
    batch_size=64,
    learning_rate=1e-3,
    weight_decay=1e-6,
    warmup_steps=100,
    grad_clip=10.0,
    seed=0,
    checkpoint_every=500,
)
"""Batches of 64 windows per member. The measured recipes (narration agreement of closed-loop
replayed proposals, chosen on held-out states 10-19 and reported on 0-9) are in the README's
world-model section."""

ROLLOUT_STEPS = 16
"""Steps each training window is imagined over without seeing a real observation."""

WORLD_MODEL_FINETUNING = TrainConfig(
    steps=1_000,
    batch_size=64,
    learning_rate=3e-4,
    weight_decay=1e-6,
    warmup_steps=50,
    grad_clip=10.0,
    seed=0,
    checkpoint_every=500,
)
"""Fine-tuning with the interleaved rollouts added to the training data (the paper's last
world-model stage); the earlier data stays in the mix so that the model is not trained on
failures alone. ``ups reproduce sim`` keeps whichever of the two models is more faithful on
held-out states."""
