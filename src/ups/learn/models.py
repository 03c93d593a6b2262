"""The residual policy and the gating classifier, and how they are saved.

Both map (observation, base action) to something about the human: the residual to the
correction ``a_human - a_base`` (normalised to [-1, 1], a tanh head, mean squared error), the
gate to the probability that the human would be in control (a sigmoid head, binary cross
entropy with the positive class weighted up, since interventions are the rare class). Their
inputs are normalised with the base policy's own normalisers when it has them: those were fitted
on the demonstrations and cover the states the robot visits, while intervention data is small
and its range is not the deployment range.

A saved model is a folder: ``model.safetensors`` (weights and normalisers) and
``manifest.json`` (kind, sizes, network config, the training data's fingerprint, the training
config and the validation metrics).
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from dataclasses import asdict
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import numpy.typing as npt
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from ups.learn.networks import CorrectionNetwork, CorrectionNetworkConfig
from ups.policies.normalizer import MinMaxNormalizer

WEIGHTS_FILE = "model.safetensors"
MANIFEST_FILE = "manifest.json"


class CorrectionModel(ABC):
    """What the residual and the gate share: two input normalisers and a network."""

    KIND: ClassVar[str]

    def __init__(
        self,
        network: CorrectionNetwork,
        config: CorrectionNetworkConfig,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
    ) -> None:
        self.network = network
        self.config = config
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer

    @staticmethod
    @abstractmethod
    def out_dim(action_dim: int) -> int: ...

    @staticmethod
    @abstractmethod
    def head(config: CorrectionNetworkConfig) -> tuple[int, ...]:
        """Hidden widths between the joint features and the output."""

    @classmethod
    def build(
        cls,
        config: CorrectionNetworkConfig,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
        seed: int,
        **extra: Any,
    ) -> Self:
        """Freshly initialised; the weights depend only on the sizes, ``config`` and ``seed``."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            network = CorrectionNetwork(
                obs_normalizer.dim,
                action_normalizer.dim,
                cls.out_dim(action_normalizer.dim),
                config,
                cls.head(config),
            )
        return cls(network, config, obs_normalizer, action_normalizer, **extra)

    def inputs(
        self, obs: npt.NDArray[np.floating[Any]], actions: npt.NDArray[np.floating[Any]]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised tensors of ``(N, D)`` observations and ``(N, A)`` base actions."""
        obs = np.asarray(obs, dtype=np.float32)
        actions = np.asarray(actions, dtype=np.float32)
        if obs.ndim != 2 or actions.ndim != 2 or obs.shape[0] != actions.shape[0]:
            raise ValueError(
                f"{self.KIND} takes (N, D) observations and (N, A) base actions, got "
                f"{obs.shape} and {actions.shape}"
            )
        return (
            torch.from_numpy(self.obs_normalizer.normalize(obs)),
            torch.from_numpy(self.action_normalizer.normalize(actions)),
        )

    def _raw(
        self, obs: npt.NDArray[np.floating[Any]], actions: npt.NDArray[np.floating[Any]]
    ) -> torch.Tensor:
        o, a = self.inputs(obs, actions)
        self.network.eval()
        with torch.no_grad():
            output: torch.Tensor = self.network(o, a)
        return output

    def _tensors(self) -> dict[str, torch.Tensor]:
        tensors = {f"network.{k}": v.contiguous() for k, v in self.network.state_dict().items()}
        tensors |= self.obs_normalizer.tensors("obs_normalizer")
        tensors |= self.action_normalizer.tensors("action_normalizer")
        return tensors

    def _extra_manifest(self) -> dict[str, Any]:
        return {}

    def save(self, directory: Path, manifest: dict[str, Any]) -> Path:
        directory.mkdir(parents=True, exist_ok=True)
        save_file(self._tensors(), str(directory / WEIGHTS_FILE))
        document = {
            "kind": self.KIND,
            "obs_dim": self.obs_normalizer.dim,
            "action_dim": self.action_normalizer.dim,
            "network": asdict(self.config),
            **self._extra_manifest(),
            **manifest,
        }
        path = directory / MANIFEST_FILE
        path.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def load(cls, directory: Path) -> Self:
        for name in (WEIGHTS_FILE, MANIFEST_FILE):
            if not (directory / name).is_file():
                raise FileNotFoundError(
                    f"{directory} has no {name}: point to a {cls.KIND} folder written by "
                    "`ups learn train`"
                )
        manifest = read_manifest(directory)
        if manifest.get("kind") != cls.KIND:
            raise ValueError(
                f"{directory} holds a {manifest.get('kind')!r} model, not a {cls.KIND}"
            )
        network = manifest["network"]
        config = CorrectionNetworkConfig(
            obs_encoder=tuple(network["obs_encoder"]),
            action_encoder=network["action_encoder"],
            predictor=tuple(network["predictor"]),
            gate_predictor=tuple(network["gate_predictor"]),
            dropout=network["dropout"],
        )
        tensors = load_file(str(directory / WEIGHTS_FILE))
        model = cls.build(
            config,
            MinMaxNormalizer.from_tensors(tensors, "obs_normalizer"),
            MinMaxNormalizer.from_tensors(tensors, "action_normalizer"),
            seed=0,
            **cls._extra_from(tensors, manifest),
        )
        prefix = "network."
        model.network.load_state_dict(
            {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        )
        model.network.eval()
        return model

    @classmethod
    def _extra_from(
        cls, tensors: dict[str, torch.Tensor], manifest: dict[str, Any]
    ) -> dict[str, Any]:
        return {}


def read_manifest(directory: Path) -> dict[str, Any]:
    manifest: dict[str, Any] = json.loads((directory / MANIFEST_FILE).read_text())
    return manifest


class ResidualPolicy(CorrectionModel):
    """``delta_a = a_human - a_base`` from (observation, base action)."""

    KIND = "residual"

    def __init__(
        self,
        network: CorrectionNetwork,
        config: CorrectionNetworkConfig,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
        delta_normalizer: MinMaxNormalizer,
    ) -> None:
        super().__init__(network, config, obs_normalizer, action_normalizer)
        self.delta_normalizer = delta_normalizer

    @staticmethod
    def out_dim(action_dim: int) -> int:
        return action_dim

    @staticmethod
    def head(config: CorrectionNetworkConfig) -> tuple[int, ...]:
        return config.predictor

    def normalised_prediction(
        self, obs: torch.Tensor, action: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        return torch.tanh(self.network(obs, action, generator))

    def targets(self, deltas: npt.NDArray[np.floating[Any]]) -> torch.Tensor:
        """The corrections as the network learns them: normalised to [-1, 1]."""
        return torch.from_numpy(self.delta_normalizer.normalize(deltas))

    def loss(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        targets: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        return nn.functional.mse_loss(self.normalised_prediction(obs, action, generator), targets)

    def predict(
        self, obs: npt.NDArray[np.floating[Any]], actions: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        """The corrections ``(N, A)`` for ``(N, D)`` observations and ``(N, A)`` base actions."""
        normalised = torch.tanh(self._raw(obs, actions)).numpy()
        return self.delta_normalizer.unnormalize(normalised)

    def _tensors(self) -> dict[str, torch.Tensor]:
        return super()._tensors() | self.delta_normalizer.tensors("delta_normalizer")

    @classmethod
    def _extra_from(
        cls, tensors: dict[str, torch.Tensor], manifest: dict[str, Any]
    ) -> dict[str, Any]:
        return {"delta_normalizer": MinMaxNormalizer.from_tensors(tensors, "delta_normalizer")}


class GatingClassifier(CorrectionModel):
    """The probability that the human would be in control at (observation, base action)."""

    KIND = "gate"

    def __init__(
        self,
        network: CorrectionNetwork,
        config: CorrectionNetworkConfig,
        obs_normalizer: MinMaxNormalizer,
        action_normalizer: MinMaxNormalizer,
        threshold: float = 0.5,
    ) -> None:
        super().__init__(network, config, obs_normalizer, action_normalizer)
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"the gate's threshold must be in (0, 1), got {threshold}")
        self.threshold = threshold

    @staticmethod
    def out_dim(action_dim: int) -> int:
        return 1

    @staticmethod
    def head(config: CorrectionNetworkConfig) -> tuple[int, ...]:
        return config.gate_predictor

    def loss(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        flags: torch.Tensor,
        pos_weight: float,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Weighted BCE; ``flags`` as floats 0 / 1."""
        logits = self.network(obs, action, generator)[:, 0]
        weight = torch.tensor(pos_weight, dtype=torch.float32)
        return nn.functional.binary_cross_entropy_with_logits(logits, flags, pos_weight=weight)

    def probability(
        self, obs: npt.NDArray[np.floating[Any]], actions: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        probs: npt.NDArray[np.float32] = torch.sigmoid(self._raw(obs, actions)[:, 0]).numpy()
        return probs

    def fires(
        self, obs: npt.NDArray[np.floating[Any]], actions: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.bool_]:
        return self.probability(obs, actions) > self.threshold

    def _extra_manifest(self) -> dict[str, Any]:
        return {"threshold": self.threshold}

    @classmethod
    def _extra_from(
        cls, tensors: dict[str, torch.Tensor], manifest: dict[str, Any]
    ) -> dict[str, Any]:
        return {"threshold": float(manifest.get("threshold", 0.5))}
