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
"""Measured on the 120 demos + 480 rollouts, as the narration agreement between imagined and
real outcomes of proposals replayed closed loop (50 grasp / 40 place cases from held-out
states): this recipe 42% / 25%; 4000 steps with batches of 128 and windows of 64 steps
32% / 0%; 3000 steps with windows of 96 about 10% / 3%. Longer training made the imagined
futures more confidently wrong: the policy, planning on them, drifts further."""

NUT_SQUARE_SEQUENCE_LENGTH = 48
"""Training windows of 2.4 s (sized for CPU training time; the phases are longer)."""

NUT_SQUARE_WORLD_MODEL_FINETUNING = TrainConfig(
    steps=300,
    batch_size=32,
    learning_rate=3e-4,
    weight_decay=1e-6,
    warmup_steps=20,
    grad_clip=100.0,
    seed=0,
    checkpoint_every=100,
)
"""Fine-tuning with the interleaved rollouts added to the training data (the paper's last
world-model stage); the earlier data stays in the mix so that the model is not trained on
failures alone. Measured as above: 8% / 3%, worse than the base model, which is why
``ups reproduce sim`` chooses between the two on held-out fidelity."""
