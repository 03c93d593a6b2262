"""An ensemble of deterministic dynamics models on the low-dimensional observation.

Why not the latent model: the proposer hands the imagined observations back to the policy, which
needs centimetre precision to decide to close its gripper. A stochastic latent that is filtered
from the history and decoded loses that precision at the very first step (measured on held-out
trajectories of the simulated task: 15 cm gripper and 5 cm object decoding error at step 0),
and the policy, planning on a world where it has not arrived yet, never closes. Here the state
*is* the last two real observations, so imagination starts exactly where reality is, and each
step predicts the change ``o[t+1] - o[t]`` from ``(o[t], o[t] - o[t-1], a[t])`` (the
difference stands in for the velocities the observation lacks).

Each member is an MLP; the members differ by initialisation and by the minibatches they are
trained on, and the imagined step is the members' mean. Their spread is the model's own
uncertainty (:attr:`EnsembleState.disagreement`), the estimate the paper leaves to future work.
Training unrolls the members over whole windows (:func:`rollout_loss`), so what is optimised is
the multi-step error the proposer sees, not only the one-step error.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from ups.imagine.protocols import Observation
from ups.policies.normalizer import MinMaxNormalizer

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
KIND = "ensemble"
"""Written into the config file, so a world-model directory says which class loads it."""


@dataclass(frozen=True)
class EnsembleWorldModelConfig:
    obs_dim: int
    action_dim: int
    members: int = 5
    hidden_dim: int = 256
    layers: int = 3
    """Hidden layers of each member's MLP."""
    linear_path: bool = True
    """Add a linear map of the inputs to each member's MLP. A controller's response to a small
    command is close to proportional, and the MLP alone under-predicted it (measured on the
    simulated task: half the real object rotation for commands below 0.05). On its own it did
    not change the narration agreement beyond sampling noise (README, world-model ablation)."""
    obs_keys: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.members < 1 or self.layers < 1 or self.hidden_dim < 1:
            raise ValueError(
                f"members, layers and hidden_dim must be positive, got {self.members}, "
                f"{self.layers}, {self.hidden_dim}"
            )

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EnsembleWorldModelConfig:
        return cls(**{**data, "obs_keys": tuple(data.get("obs_keys", ()))})


class EnsembleLinear(nn.Module):
    """``members`` independent linear layers applied to a ``(members, N, in)`` batch at once."""

    def __init__(self, members: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(members, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleDynamics(nn.Module):
    """The members' networks; inputs and outputs are normalised (see :class:`Scales`)."""

    def __init__(self, config: EnsembleWorldModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        sizes = [2 * c.obs_dim + c.action_dim] + [c.hidden_dim] * c.layers
        self.hidden = nn.ModuleList(
            EnsembleLinear(c.members, a, b) for a, b in itertools.pairwise(sizes)
        )
        self.out = EnsembleLinear(c.members, c.hidden_dim, c.obs_dim)
        self.linear = EnsembleLinear(c.members, sizes[0], c.obs_dim) if c.linear_path else None

    def forward(
        self, obs: torch.Tensor, velocity: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        """Normalised change of each member, ``(members, N, D)`` from ``(members, N, .)``."""
        inputs = torch.cat([obs, velocity, action], dim=-1)
        x = inputs
        for layer in self.hidden:
            x = nn.functional.silu(nn.functional.layer_norm(layer(x), (self.config.hidden_dim,)))
        out: torch.Tensor = self.out(x)
        return out if self.linear is None else out + self.linear(inputs)


@dataclass(frozen=True)
class Scales:
    """How observations, per-step changes and actions are normalised.

    Observations and actions span [-1, 1] (min-max). A per-step change is divided by the
    standard deviation of that dimension's changes in the data, so a gripper that moves 1 mm a
    step and an object that moves 1 cm weigh alike in the loss.
    """

    obs: MinMaxNormalizer
    action: MinMaxNormalizer
    delta_std: npt.NDArray[np.float32]

    def tensors(self) -> dict[str, torch.Tensor]:
        return (
            self.obs.tensors("obs_normalizer")
            | self.action.tensors("action_normalizer")
            | {"delta_std": torch.from_numpy(self.delta_std)}
        )

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor]) -> Scales:
        return cls(
            MinMaxNormalizer.from_tensors(tensors, "obs_normalizer"),
            MinMaxNormalizer.from_tensors(tensors, "action_normalizer"),
            tensors["delta_std"].numpy().astype(np.float32),
        )


@dataclass(frozen=True)
class EnsembleState:
    """K imaginations: the last two observations (raw units) and the spread accumulated so far.

    Implements :class:`ups.imagine.protocols.WorldState`.
    """

    previous: torch.Tensor
    """Shape ``(K, D)``."""
    current: torch.Tensor
    """Shape ``(K, D)``."""
    disagreement: torch.Tensor
    """Shape ``(K,)``: sum over the imagined steps of the members' normalised spread."""

    @property
    def batch_size(self) -> int:
        return int(self.current.shape[0])


def ensemble_step(
    network: EnsembleDynamics,
    scales: Scales,
    previous: torch.Tensor,
    current: torch.Tensor,
    action: torch.Tensor,
) -> torch.Tensor:
    """Each member's next observation ``(members, N, D)`` from raw ``(members, N, .)`` inputs."""
    obs_scale = torch.from_numpy(scales.obs.scale)
    obs_offset = torch.from_numpy(scales.obs.offset)
    delta_std = torch.from_numpy(scales.delta_std)
    normalised_action = (action - torch.from_numpy(scales.action.offset)) * torch.from_numpy(
        scales.action.scale
    )
    change: torch.Tensor = network(
        (current - obs_offset) * obs_scale, (current - previous) / delta_std, normalised_action
    )
    return current + change * delta_std


class EnsembleWorldModel:
    """The trained ensemble behind :class:`ups.imagine.protocols.WorldModel`."""

    def __init__(self, network: EnsembleDynamics, scales: Scales) -> None:
        c = network.config
        if scales.obs.dim != c.obs_dim or scales.action.dim != c.action_dim:
            raise ValueError(
                f"normalizers of sizes {scales.obs.dim}/{scales.action.dim} do not match the "
                f"config's obs_dim {c.obs_dim} / action_dim {c.action_dim}"
            )
        self.network = network.eval()
        self.scales = scales

    @property
    def config(self) -> EnsembleWorldModelConfig:
        return self.network.config

    @classmethod
    def create(
        cls, config: EnsembleWorldModelConfig, scales: Scales, seed: int
    ) -> EnsembleWorldModel:
        """A freshly initialised model; the weights depend only on ``config`` and ``seed``."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            network = EnsembleDynamics(config)
        return cls(network, scales)

    def start(self, obs_history: list[Observation], k: int) -> EnsembleState:
        if not obs_history:
            raise ValueError("the observation history is empty: pass at least one observation")
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        last = [np.asarray(o.low_dim, dtype=np.float32) for o in obs_history[-2:]]
        if last[-1].shape != (self.config.obs_dim,):
            raise ValueError(
                f"observations must have {self.config.obs_dim} values, got shape {last[-1].shape}"
            )
        previous, current = (torch.from_numpy(last[0]), torch.from_numpy(last[-1]))
        return EnsembleState(
            previous.expand(k, -1).clone(), current.expand(k, -1).clone(), torch.zeros(k)
        )

    @torch.no_grad()
    def imagine(
        self,
        state: EnsembleState,
        actions: npt.NDArray[np.floating[Any]],
        generator: np.random.Generator,
    ) -> tuple[EnsembleState, npt.NDArray[np.float32]]:
        """The members' mean, step by step; the generator is unused (the model is deterministic)."""
        actions = self._checked(state, actions)
        members = self.config.members
        inputs = torch.from_numpy(actions)
        obs_scale = torch.from_numpy(self.scales.obs.scale)
        previous, current, disagreement = state.previous, state.current, state.disagreement
        decoded = []
        for t in range(actions.shape[1]):
            predicted = ensemble_step(
                self.network,
                self.scales,
                previous.expand(members, -1, -1),
                current.expand(members, -1, -1),
                inputs[:, t].expand(members, -1, -1),
            )
            previous, current = current, predicted.mean(dim=0)
            spread = predicted.std(dim=0, correction=0)
            disagreement = disagreement + (spread * obs_scale).norm(dim=-1)
            decoded.append(current)
        observations = torch.stack(decoded, dim=1).numpy()
        return EnsembleState(previous, current, disagreement), observations

    @torch.no_grad()
    def imagine_members(
        self, state: EnsembleState, actions: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        """Each member alone, open loop on ``actions`` ``(K, H, A)``: ``(members, K, H, D)``.

        Where :meth:`imagine` follows the members' mean, here every member follows its own
        prediction, so a plan the members disagree about ends in different outcomes: the
        narrations of these rollouts are the model's uncertainty in the verifier's terms.
        """
        actions = self._checked(state, actions)
        members = self.config.members
        inputs = torch.from_numpy(actions)
        previous = state.previous.expand(members, -1, -1)
        current = state.current.expand(members, -1, -1)
        decoded = []
        for t in range(actions.shape[1]):
            predicted = ensemble_step(
                self.network, self.scales, previous, current, inputs[:, t].expand(members, -1, -1)
            )
            previous, current = current, predicted
            decoded.append(current)
        return torch.stack(decoded, dim=2).numpy()

    def _checked(
        self, state: EnsembleState, actions: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        checked = np.asarray(actions, dtype=np.float32)
        expected = (state.batch_size, self.config.action_dim)
        if checked.ndim != 3 or (checked.shape[0], checked.shape[2]) != expected:
            raise ValueError(
                f"actions must have shape ({expected[0]}, H, {expected[1]}), got {checked.shape}"
            )
        return checked

    def save(self, directory: Path | str, metadata: dict[str, Any] | None = None) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {f"network.{k}": v.contiguous() for k, v in self.network.state_dict().items()}
        save_file(tensors | self.scales.tensors(), str(directory / WEIGHTS_FILE))
        document = {"kind": KIND, "world_model": asdict(self.config), "metadata": metadata or {}}
        (directory / CONFIG_FILE).write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, directory: Path | str) -> EnsembleWorldModel:
        directory = Path(directory)
        for name in (WEIGHTS_FILE, CONFIG_FILE):
            if not (directory / name).exists():
                raise FileNotFoundError(
                    f"{directory} has no {name}: point to a directory written by "
                    "EnsembleWorldModel.save (a task's train-world-model command writes one)"
                )
        document = json.loads((directory / CONFIG_FILE).read_text())
        if document.get("kind") != KIND:
            raise ValueError(
                f"{directory} holds a {document.get('kind', 'latent')!r} world model, not an "
                f"{KIND!r} one"
            )
        config = EnsembleWorldModelConfig.from_json(document["world_model"])
        tensors = load_file(str(directory / WEIGHTS_FILE))
        model = cls.create(config, Scales.from_tensors(tensors), seed=0)
        prefix = "network."
        model.network.load_state_dict(
            {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        )
        return model
