"""A Dreamer-style latent world model on the low-dimensional observation.

Encoder ``obs -> embedding``; a recurrent state-space model (RSSM) whose state is a
deterministic GRU state ``h`` plus a Gaussian stochastic latent ``z``; a prior ``p(z | h)`` used
to imagine, a posterior ``q(z | h, embedding)`` used to filter real observations; a decoder
``(h, z) -> obs``. Training maximises the ELBO with DreamerV3's KL balancing (the prior is pulled
to the posterior harder than the reverse) and free nats (no KL penalty below a budget, so the
latent is not squeezed empty).

One addition to Dreamer: an open-loop term. The verifier judges where the objects end up after
a whole phase (80+ steps) of imagination, so from a filtered state partway through each training
window the prior is rolled over the remaining actions and its decoded observations are
penalised too. This trains exactly what the proposer uses.

The protocol's history carries observations only, not the actions between them; the model
is therefore trained with the actions of each window's first ``context - 1`` transitions
hidden (zeroed), which is how :meth:`LatentWorldModel.start` filters a real history.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from safetensors.torch import load_file, save_file
from torch import nn
from torch.distributions import Normal, kl_divergence

from ups.imagine.protocols import Observation
from ups.policies.normalizer import MinMaxNormalizer

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
KIND = "latent"
"""Written into the config file, so a world-model directory says which class loads it."""


@dataclass(frozen=True)
class LatentWorldModelConfig:
    obs_dim: int
    action_dim: int
    embed_dim: int = 128
    deter_dim: int = 256
    stoch_dim: int = 32
    hidden_dim: int = 256
    min_std: float = 0.1
    context: int = 2
    """Real observations :meth:`LatentWorldModel.start` filters (the last of the history)."""
    free_nats: float = 1.0
    dyn_scale: float = 0.5
    rep_scale: float = 0.1
    open_loop_scale: float = 1.0
    obs_keys: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.context < 1:
            raise ValueError(f"context must be at least 1 observation, got {self.context}")

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> LatentWorldModelConfig:
        return cls(**{**data, "obs_keys": tuple(data.get("obs_keys", ()))})


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden),
        nn.LayerNorm(hidden),
        nn.SiLU(),
        nn.Linear(hidden, hidden),
        nn.LayerNorm(hidden),
        nn.SiLU(),
        nn.Linear(hidden, out_dim),
    )


@dataclass(frozen=True)
class LatentState:
    """Batched RSSM state; implements :class:`ups.imagine.protocols.SelectableState`."""

    deter: torch.Tensor
    """Shape ``(K, deter_dim)``."""
    stoch: torch.Tensor
    """Shape ``(K, stoch_dim)``."""

    @property
    def batch_size(self) -> int:
        return int(self.deter.shape[0])

    def select(self, samples: Sequence[int]) -> LatentState:
        index = torch.as_tensor(list(samples), dtype=torch.long)
        return LatentState(self.deter[index], self.stoch[index])


class RSSM(nn.Module):
    """The networks of the world model; all inputs and outputs are normalised."""

    def __init__(self, config: LatentWorldModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = _mlp(c.obs_dim, c.hidden_dim, c.embed_dim)
        self.transition_input = nn.Sequential(
            nn.Linear(c.stoch_dim + c.action_dim, c.hidden_dim),
            nn.LayerNorm(c.hidden_dim),
            nn.SiLU(),
        )
        self.gru = nn.GRUCell(c.hidden_dim, c.deter_dim)
        self.prior_head = _mlp(c.deter_dim, c.hidden_dim, 2 * c.stoch_dim)
        self.posterior_head = _mlp(c.deter_dim + c.embed_dim, c.hidden_dim, 2 * c.stoch_dim)
        self.decoder = _mlp(c.deter_dim + c.stoch_dim, c.hidden_dim, c.obs_dim)

    def initial(self, batch: int) -> LatentState:
        return LatentState(
            torch.zeros(batch, self.config.deter_dim), torch.zeros(batch, self.config.stoch_dim)
        )

    def _gaussian(self, raw: torch.Tensor) -> Normal:
        mean, std = raw.chunk(2, dim=-1)
        return Normal(mean, nn.functional.softplus(std) + self.config.min_std)

    def step_deter(self, state: LatentState, action: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.gru(
            self.transition_input(torch.cat([state.stoch, action], dim=-1)), state.deter
        )
        return out

    def prior(self, deter: torch.Tensor) -> Normal:
        return self._gaussian(self.prior_head(deter))

    def posterior(self, deter: torch.Tensor, embedding: torch.Tensor) -> Normal:
        return self._gaussian(self.posterior_head(torch.cat([deter, embedding], dim=-1)))

    def decode(self, deter: torch.Tensor, stoch: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.decoder(torch.cat([deter, stoch], dim=-1))
        return out


def _sample(distribution: Normal, noise: torch.Tensor) -> torch.Tensor:
    """Reparameterised sample with externally drawn standard-normal noise."""
    return distribution.mean + distribution.stddev * noise


@dataclass(frozen=True)
class LossParts:
    total: torch.Tensor
    reconstruction: torch.Tensor
    kl: torch.Tensor
    open_loop: torch.Tensor


def sequence_loss(
    model: RSSM, obs: torch.Tensor, actions: torch.Tensor, generator: torch.Generator
) -> LossParts:
    """ELBO + open-loop loss of normalised windows ``obs`` (B, L, D) and ``actions`` (B, L, A).

    ``actions[:, t]`` is taken after ``obs[:, t]``; the first ``context - 1`` are hidden.
    """
    c = model.config
    batch, length, _ = obs.shape
    hidden = min(c.context - 1, length - 1)
    inputs = actions.clone()
    inputs[:, :hidden] = 0.0
    embeddings = model.encoder(obs)
    state = model.initial(batch)
    # Only the recurrence is sequential: priors, decodings and KLs are batched over time after.
    deters, stochs, post_means, post_stds = [], [], [], []
    for t in range(length):
        deter = model.step_deter(state, inputs[:, t - 1]) if t else state.deter
        post = model.posterior(deter, embeddings[:, t])
        state = LatentState(deter, _sample(post, torch.randn(post.mean.shape, generator=generator)))
        deters.append(deter)
        stochs.append(state.stoch)
        post_means.append(post.mean)
        post_stds.append(post.stddev)
    deter_seq, stoch_seq = torch.stack(deters, dim=1), torch.stack(stochs, dim=1)
    reconstruction = ((model.decode(deter_seq, stoch_seq) - obs) ** 2).sum(-1).mean()
    if length > 1:  # the first state has no transition to learn
        prior = model.prior(deter_seq[:, 1:])
        mean, std = torch.stack(post_means, dim=1)[:, 1:], torch.stack(post_stds, dim=1)[:, 1:]
        dyn_kl = kl_divergence(Normal(mean.detach(), std.detach()), prior).sum(-1)
        rep_kl = kl_divergence(
            Normal(mean, std), Normal(prior.mean.detach(), prior.stddev.detach())
        ).sum(-1)
        dyn = torch.clamp(dyn_kl, min=c.free_nats).mean()
        rep = torch.clamp(rep_kl, min=c.free_nats).mean()
    else:
        dyn = rep = torch.tensor(0.0)
    start_state = LatentState(deters[hidden], stochs[hidden])
    open_loop = _open_loop_error(model, start_state, obs, inputs, hidden, generator)
    total = reconstruction + c.dyn_scale * dyn + c.rep_scale * rep + c.open_loop_scale * open_loop
    return LossParts(total, reconstruction, dyn, open_loop)


def _open_loop_error(
    model: RSSM,
    state: LatentState,
    obs: torch.Tensor,
    actions: torch.Tensor,
    start: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """Mean squared decoding error of imagining from the filtered ``state`` at ``start`` on."""
    length = obs.shape[1]
    if start >= length - 1:
        return torch.tensor(0.0)
    deters, stochs = [], []
    for t in range(start + 1, length):
        deter = model.step_deter(state, actions[:, t - 1])
        prior = model.prior(deter)
        state = LatentState(
            deter, _sample(prior, torch.randn(prior.mean.shape, generator=generator))
        )
        deters.append(deter)
        stochs.append(state.stoch)
    decoded = model.decode(torch.stack(deters, dim=1), torch.stack(stochs, dim=1))
    return ((decoded - obs[:, start + 1 :]) ** 2).sum(-1).mean()


class LatentWorldModel:
    """The trained model behind :class:`ups.imagine.protocols.WorldModel`."""

    def __init__(
        self,
        network: RSSM,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
    ) -> None:
        c = network.config
        if obs_normalizer.dim != c.obs_dim or action_normalizer.dim != c.action_dim:
            raise ValueError(
                f"normalizers of sizes {obs_normalizer.dim}/{action_normalizer.dim} do not match "
                f"the config's obs_dim {c.obs_dim} / action_dim {c.action_dim}"
            )
        self.network = network.eval()
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer

    @property
    def config(self) -> LatentWorldModelConfig:
        return self.network.config

    @classmethod
    def create(
        cls,
        config: LatentWorldModelConfig,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
        seed: int,
    ) -> LatentWorldModel:
        """A freshly initialised model; the weights depend only on ``config`` and ``seed``."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            network = RSSM(config)
        return cls(network, obs_normalizer, action_normalizer)

    def _obs_tensor(self, low_dim: npt.NDArray[np.floating[Any]]) -> torch.Tensor:
        array = np.asarray(low_dim, dtype=np.float32)
        if array.shape[-1] != self.config.obs_dim:
            raise ValueError(
                f"observations must have {self.config.obs_dim} values, got shape {array.shape}"
            )
        return torch.from_numpy(self.obs_normalizer.normalize(array))

    @torch.no_grad()
    def filter(
        self,
        obs: npt.NDArray[np.floating[Any]],
        actions: npt.NDArray[np.floating[Any]] | None = None,
    ) -> LatentState:
        """Posterior state after the observations ``obs`` (K, L, D) and the actions between them.

        ``actions`` (K, L - 1, A) may be None: the transitions are then taken with hidden
        actions, as the model was trained for the first ``context - 1`` of every window.
        """
        normalised = self._obs_tensor(obs)
        batch, length, _ = normalised.shape
        if actions is None:
            inputs = torch.zeros(batch, max(length - 1, 0), self.config.action_dim)
        else:
            inputs = torch.from_numpy(self.action_normalizer.normalize(actions))
        embeddings = self.network.encoder(normalised)
        state = self.network.initial(batch)
        for t in range(length):
            deter = self.network.step_deter(state, inputs[:, t - 1]) if t else state.deter
            state = LatentState(deter, self.network.posterior(deter, embeddings[:, t]).mean)
        return state

    def start(self, obs_history: list[Observation], k: int) -> LatentState:
        if not obs_history:
            raise ValueError("the observation history is empty: pass at least one observation")
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        recent = np.stack([np.asarray(o.low_dim) for o in obs_history[-self.config.context :]])
        state = self.filter(recent[None])
        return LatentState(state.deter.expand(k, -1).clone(), state.stoch.expand(k, -1).clone())

    @torch.no_grad()
    def imagine(
        self,
        state: LatentState,
        actions: npt.NDArray[np.floating[Any]],
        generator: np.random.Generator,
    ) -> tuple[LatentState, npt.NDArray[np.float32]]:
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 3 or actions.shape[0] != state.batch_size:
            raise ValueError(
                f"actions must have shape ({state.batch_size}, H, {self.config.action_dim}), "
                f"got {actions.shape}"
            )
        inputs = torch.from_numpy(self.action_normalizer.normalize(actions))
        noise = torch.from_numpy(
            generator.standard_normal(
                (actions.shape[1], state.batch_size, self.config.stoch_dim)
            ).astype(np.float32)
        )
        decoded = []
        for t in range(actions.shape[1]):
            deter = self.network.step_deter(state, inputs[:, t])
            stoch = _sample(self.network.prior(deter), noise[t])
            state = LatentState(deter, stoch)
            decoded.append(self.network.decode(deter, stoch))
        observations = torch.stack(decoded, dim=1).numpy()
        return state, self.obs_normalizer.unnormalize(observations)

    def save(self, directory: Path | str, metadata: dict[str, Any] | None = None) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {f"network.{k}": v.contiguous() for k, v in self.network.state_dict().items()}
        tensors |= self.obs_normalizer.tensors("obs_normalizer")
        tensors |= self.action_normalizer.tensors("action_normalizer")
        save_file(tensors, str(directory / WEIGHTS_FILE))
        document = {"kind": KIND, "world_model": asdict(self.config), "metadata": metadata or {}}
        (directory / CONFIG_FILE).write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, directory: Path | str) -> LatentWorldModel:
        directory = Path(directory)
        for name in (WEIGHTS_FILE, CONFIG_FILE):
            if not (directory / name).exists():
                raise FileNotFoundError(
                    f"{directory} has no {name}: point to a directory written by "
                    "LatentWorldModel.save (a task's train-world-model command writes one)"
                )
        config = LatentWorldModelConfig.from_json(
            json.loads((directory / CONFIG_FILE).read_text())["world_model"]
        )
        tensors = load_file(str(directory / WEIGHTS_FILE))
        prefix = "network."
        model = cls.create(
            config,
            MinMaxNormalizer.from_tensors(tensors, "obs_normalizer"),
            MinMaxNormalizer.from_tensors(tensors, "action_normalizer"),
            seed=0,
        )
        model.network.load_state_dict(
            {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        )
        return model
