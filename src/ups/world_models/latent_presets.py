"""The configuration the shipped NutAssemblySquare latent world model was trained with.

``ups task nut-square train-world-model`` uses these by default, so rerunning it on the same
data with one torch thread reproduces the shipped weights byte for byte.
"""

from __future__ import annotations

from ups.policies.training import TrainConfig
from ups.tasks.nut_square.env import ACTION_DIM
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT
from ups.world_models.latent import LatentWorldModelConfig

NUT_SQUARE_WORLD_MODEL = LatentWorldModelConfig(
    obs_dim=OBS_DIM,
    action_dim=ACTION_DIM,
    embed_dim=64,
    deter_dim=128,
    stoch_dim=16,
    hidden_dim=128,
    context=2,
    obs_keys=tuple(key for key, _ in OBS_LAYOUT),
)

NUT_SQUARE_WORLD_MODEL_TRAINING = TrainConfig(
    steps=1_200,
    batch_size=32,
    learning_rate=1e-3,
    weight_decay=1e-6,
    warmup_steps=100,
    grad_clip=100.0,
    seed=0,
    checkpoint_every=100,
)

NUT_SQUARE_SEQUENCE_LENGTH = 48
"""Training windows of 2.4 s (sized for CPU training time; the phases are longer)."""

NUT_SQUARE_WORLD_MODEL_FINETUNING = TrainConfig(
    steps=400,
    batch_size=32,
    learning_rate=3e-4,
    weight_decay=1e-6,
    warmup_steps=20,
    grad_clip=100.0,
    seed=0,
    checkpoint_every=100,
)
"""Fine-tuning on the interleaved rollouts (the paper's last world-model stage)."""
