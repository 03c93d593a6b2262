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
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT
from ups.world_models.latent import LatentWorldModelConfig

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

WORLD_MODEL = LatentWorldModelConfig(
    obs_dim=OBS_DIM,
    action_dim=ACTION_DIM,
    embed_dim=64,
    deter_dim=128,
    stoch_dim=16,
    hidden_dim=128,
    context=2,
    obs_keys=tuple(key for key, _ in OBS_LAYOUT),
)

WORLD_MODEL_TRAINING = TrainConfig(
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

SEQUENCE_LENGTH = 48
"""Training windows of 2.4 s (sized for CPU training time; the phases are longer)."""

WORLD_MODEL_FINETUNING = TrainConfig(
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
