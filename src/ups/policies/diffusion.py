"""Diffusion policy over action chunks (Chi et al., 2023), for low-dimensional observations.

The policy sees the last ``To`` observations, denoises a chunk of ``Hp`` actions that starts at
the oldest of them, and hands out the ``Ha`` actions from the current step on. Training uses
the DDPM forward process; sampling runs DDIM with ``eta = 0``, which is deterministic given
its initial noise, so drawing that noise from the caller's numpy generator makes K samples
reproducible exactly. Both schedulers are ``diffusers``' own.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import torch
from diffusers import DDIMScheduler, DDPMScheduler
from safetensors.torch import load_file, save_file
from torch import nn

from ups.policies.denoisers import DenoiserConfig, build_denoiser
from ups.policies.normalizer import MinMaxNormalizer

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


@dataclass(frozen=True)
class DiffusionPolicyConfig:
    obs_dim: int
    action_dim: int
    obs_horizon: int = 2
    prediction_horizon: int = 16
    action_horizon: int = 8
    train_diffusion_steps: int = 100
    inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: Literal["epsilon", "sample"] = "epsilon"
    """What the network predicts: the noise (DDPM's choice) or the clean chunk."""
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    obs_keys: tuple[str, ...] = ()
    """Names of the observation parts in the flat vector (documentation and a layout check)."""

    def __post_init__(self) -> None:
        if self.obs_horizon < 1:
            raise ValueError(f"obs_horizon must be at least 1, got {self.obs_horizon}")
        if self.obs_horizon - 1 + self.action_horizon > self.prediction_horizon:
            raise ValueError(
                f"the executed actions (steps {self.obs_horizon - 1}.."
                f"{self.obs_horizon - 2 + self.action_horizon}) must lie inside the predicted "
                f"chunk of {self.prediction_horizon}: raise prediction_horizon or lower "
                "action_horizon / obs_horizon"
            )
        if not 0 < self.inference_steps <= self.train_diffusion_steps:
            raise ValueError(
                f"inference_steps must be in 1..{self.train_diffusion_steps}, "
                f"got {self.inference_steps}"
            )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DiffusionPolicyConfig:
        fields = dict(data)
        denoiser = dict(fields.pop("denoiser", {}))
        for key in ("unet_channels", "mlp_hidden"):
            if key in denoiser:
                denoiser[key] = tuple(denoiser[key])
        fields["obs_keys"] = tuple(fields.get("obs_keys", ()))
        return cls(denoiser=DenoiserConfig(**denoiser), **fields)


# diffusers' schedulers carry no type information; they are handled as Any.
def _ddpm(config: DiffusionPolicyConfig) -> Any:
    return DDPMScheduler(  # type: ignore[no-untyped-call]
        num_train_timesteps=config.train_diffusion_steps,
        beta_schedule=config.beta_schedule,
        clip_sample=True,
        prediction_type=config.prediction_type,
    )


def _ddim(config: DiffusionPolicyConfig) -> Any:
    scheduler: Any = DDIMScheduler(  # type: ignore[no-untyped-call]
        num_train_timesteps=config.train_diffusion_steps,
        beta_schedule=config.beta_schedule,
        clip_sample=True,
        set_alpha_to_one=True,
        prediction_type=config.prediction_type,
    )
    scheduler.set_timesteps(config.inference_steps)
    return scheduler


class DiffusionPolicy:
    """A trained (or training) diffusion policy; implements :class:`ups.imagine.protocols.Policy`.

    ``denoiser`` is the network used for sampling (the EMA copy once trained).
    """

    def __init__(
        self,
        config: DiffusionPolicyConfig,
        denoiser: nn.Module,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
    ) -> None:
        if obs_normalizer.dim != config.obs_dim or action_normalizer.dim != config.action_dim:
            raise ValueError(
                f"normalizers of sizes {obs_normalizer.dim}/{action_normalizer.dim} do not match "
                f"the config's obs_dim {config.obs_dim} / action_dim {config.action_dim}"
            )
        self.config = config
        self.denoiser = denoiser
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer
        self.train_scheduler = _ddpm(config)
        self.sample_scheduler = _ddim(config)

    @classmethod
    def create(
        cls,
        config: DiffusionPolicyConfig,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
        seed: int,
    ) -> DiffusionPolicy:
        """A freshly initialised policy; the weights depend only on ``config`` and ``seed``."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            denoiser = build_denoiser(
                config.denoiser,
                config.action_dim,
                config.prediction_horizon,
                config.obs_horizon * config.obs_dim,
            )
        return cls(config, denoiser, obs_normalizer, action_normalizer)

    @property
    def obs_horizon(self) -> int:
        return self.config.obs_horizon

    @property
    def action_horizon(self) -> int:
        return self.config.action_horizon

    def _condition(self, obs_history: torch.Tensor) -> torch.Tensor:
        return self.obs_normalizer.normalize_torch(obs_history).flatten(start_dim=1)

    def loss(
        self, obs_history: torch.Tensor, actions: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        """Denoising loss of a batch: ``(B, To, D)`` histories, ``(B, Hp, A)`` chunks."""
        clean = self.action_normalizer.normalize_torch(actions)
        noise = torch.randn(clean.shape, generator=generator)
        steps = torch.randint(
            0, self.config.train_diffusion_steps, (clean.shape[0],), generator=generator
        )
        noisy = self.train_scheduler.add_noise(clean, noise, steps)
        predicted = self.denoiser(noisy, steps, self._condition(obs_history))
        target = noise if self.config.prediction_type == "epsilon" else clean
        return nn.functional.mse_loss(predicted, target)

    def _check_history(self, obs_history: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        history = np.asarray(obs_history, dtype=np.float32)
        expected = (self.config.obs_horizon, self.config.obs_dim)
        if history.ndim != 3 or history.shape[1:] != expected:
            raise ValueError(
                f"obs_history must have shape (B, {expected[0]}, {expected[1]}), "
                f"got {history.shape}; pass the last {expected[0]} observation vectors, oldest "
                "first, with a leading batch axis"
            )
        if not np.all(np.isfinite(history)):
            raise ValueError("obs_history contains NaN or infinite values")
        return history

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return (self.config.prediction_horizon, self.config.action_dim)

    def sample_chunks(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        """The full predicted chunks, shape ``(B, k, Hp, A)`` (sample_ cuts the executed part)."""
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        history = self._check_history(obs_history)
        batch = history.shape[0]
        noise = generator.standard_normal((batch * k, *self.noise_shape))
        chunks = self._denoise(np.repeat(history, k, axis=0), noise)
        return chunks.reshape(batch, k, *self.noise_shape)

    def sample(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        """``k`` executable chunks per history, shape ``(B, k, Ha, A)``, in one batched call."""
        return self._executable(self.sample_chunks(obs_history, k, generator))

    def sample_from_noise(
        self, obs_history: npt.NDArray[np.floating[Any]], noise: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        """Executable chunks ``(B, Ha, A)``: DDIM at eta = 0 is deterministic given its noise."""
        history = self._check_history(obs_history)
        noise = np.asarray(noise)
        expected = (history.shape[0], *self.noise_shape)
        if noise.shape != expected:
            raise ValueError(
                f"noise must have shape {expected} (one per history), got {noise.shape}"
            )
        return self._executable(self._denoise(history, noise))

    def _executable(self, chunks: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        start = self.config.obs_horizon - 1
        return chunks[..., start : start + self.config.action_horizon, :]

    @torch.no_grad()
    def _denoise(
        self, history: npt.NDArray[np.float32], noise: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        cond = self._condition(torch.from_numpy(history))
        sample = torch.from_numpy(noise.astype(np.float32))
        self.denoiser.eval()
        for step in self.sample_scheduler.timesteps:
            steps = torch.full((sample.shape[0],), int(step), dtype=torch.long)
            predicted = self.denoiser(sample, steps, cond)
            sample = self.sample_scheduler.step(predicted, int(step), sample, eta=0.0).prev_sample
        actions: npt.NDArray[np.float32] = self.action_normalizer.unnormalize_torch(sample).numpy()
        return actions

    def save(self, directory: Path | str, metadata: dict[str, Any] | None = None) -> None:
        """Write ``model.safetensors`` (weights + normalizers) and ``config.json``."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {f"denoiser.{k}": v.contiguous() for k, v in self.denoiser.state_dict().items()}
        tensors |= self.obs_normalizer.tensors("obs_normalizer")
        tensors |= self.action_normalizer.tensors("action_normalizer")
        save_file(tensors, str(directory / WEIGHTS_FILE))
        document = {"policy": self.config.to_json(), "metadata": metadata or {}}
        (directory / CONFIG_FILE).write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, directory: Path | str) -> DiffusionPolicy:
        directory = Path(directory)
        for name in (WEIGHTS_FILE, CONFIG_FILE):
            if not (directory / name).exists():
                raise FileNotFoundError(
                    f"{directory} has no {name}: point to a directory written by "
                    "DiffusionPolicy.save (a task's train-policy command writes one)"
                )
        config = DiffusionPolicyConfig.from_json(
            json.loads((directory / CONFIG_FILE).read_text())["policy"]
        )
        tensors = load_file(str(directory / WEIGHTS_FILE))
        prefix = "denoiser."
        weights = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        policy = cls.create(
            config,
            MinMaxNormalizer.from_tensors(tensors, "obs_normalizer"),
            MinMaxNormalizer.from_tensors(tensors, "action_normalizer"),
            seed=0,
        )
        policy.denoiser.load_state_dict(weights)
        policy.denoiser.eval()
        return policy
