"""An ensemble of deterministic dynamics models on the low-dimensional observation.

Why not the latent model: the proposer hands the imagined observations back to the policy, which
needs centimetre precision to decide to close its gripper. A stochastic latent that is filtered
from the history and decoded loses that precision at the very first step (measured on held-out
trajectories of the simulated task: 15 cm gripper and 5 cm object decoding error at step 0),
and the policy, planning on a world where it has not arrived yet, never closes. Here the state
*is* the last two real observations, so imagination starts exactly where reality is, and each
transition predicts the changes ``o[t+1] - o[t], ..., o[t+c] - o[t+c-1]`` from
``(o[t], o[t] - o[t-1], a[t], ..., a[t+c-1])`` (the difference stands in for the velocities
the observation lacks; ``c`` is :attr:`EnsembleWorldModelConfig.chunk_steps`, one step or one
chunk of the policy's actions).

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
from collections.abc import Iterator, Sequence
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
    tied_changes: tuple[TiedChange, ...] = ()
    """Dimensions whose per-step change is not predicted but follows from other dimensions'
    changes: ``(i, ((j, w), ...))`` sets the change of dimension ``i`` to the sum of ``w`` times
    the change of dimension ``j``. An observation that holds a quantity twice (an absolute
    position and the same position relative to the gripper) stays consistent in imagination
    only if one copy is derived from the other; predicting both lets them drift apart, and a
    policy reading both then sees a world that cannot exist. Ties are applied in order, so a
    source may be a dimension tied earlier in the list."""
    unit_vectors: tuple[tuple[int, ...], ...] = ()
    """Groups of dimensions that hold a unit vector (a direction, a (sin, cos) pair), each
    imagined step projected back onto the unit sphere. Predicted component by component, a
    vector turning through a large angle cuts the corner and shrinks (measured on the
    simulated task: a (sin, cos) yaw of norm 0.68 after a half turn), and its components then
    no longer say which way it points."""

    moving_groups: tuple[tuple[int, ...], ...] = ()
    """Groups of dimensions (an object's pose) that change only while the object moves: each
    transition also predicts, per group, the probability that the object moves, and the
    group's predicted change is scaled by it. An object at rest stays at rest unless something
    moves it, but a network that predicts its change from the gripper's learns the carried
    object's motion and leaks it to the released one: on the simulated task the imagined object,
    let go on the peg, rose with the retreating gripper, 5 cm while the gripper was 15 cm away,
    and a real placement was imagined as a drop. With the object's pose gated, those drops went
    from 11 to 1 in 100 proposals, but other errors took their place and the place agreement
    stayed where it was (README, world-model ablation), so the task's preset has no groups. The
    probability can also be trained on whether the object really moved (``moving_scale`` of
    :func:`ups.world_models.ensemble_training.rollout_loss`). Tied dimensions derive their
    change and cannot be in a group."""

    chunk_steps: int = 1
    """Steps one transition predicts: the next ``chunk_steps`` observations at once, from the
    last two and the chunk's actions. A policy that executes chunks of actions needs the
    imagined world only at their ends, and a model applied once per chunk compounds its error
    over a quarter of the steps (with chunks of 4), so a training window of the same cost covers
    four times the horizon. Imagination in pieces that are not whole chunks repeats the piece's
    last action to fill the chunk (a proposer whose policy executes chunks of this size never
    does). On the simulated task chunks of 4 were less precise per step and imagined fewer
    real placements (README, world-model ablation), so its preset keeps 1."""

    def __post_init__(self) -> None:
        if min(self.members, self.layers, self.hidden_dim, self.chunk_steps) < 1:
            raise ValueError(
                f"members, layers, hidden_dim and chunk_steps must be positive, got "
                f"{self.members}, {self.layers}, {self.hidden_dim}, {self.chunk_steps}"
            )
        _check_ties(self.tied_changes, self.obs_dim)
        _check_disjoint_groups(
            self.unit_vectors, self.obs_dim, "unit vector", (2, "two dimensions")
        )
        _check_moving_groups(self.moving_groups, self.tied_changes, self.obs_dim)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EnsembleWorldModelConfig:
        ties = tuple(
            (int(i), tuple((int(j), float(w)) for j, w in sources))
            for i, sources in data.get("tied_changes", ())
        )

        def groups(key: str) -> tuple[tuple[int, ...], ...]:
            return tuple(tuple(int(d) for d in group) for group in data.get(key, ()))

        return cls(
            **{
                **data,
                "obs_keys": tuple(data.get("obs_keys", ())),
                "tied_changes": ties,
                "unit_vectors": groups("unit_vectors"),
                "moving_groups": groups("moving_groups"),
            }
        )


TiedChange = tuple[int, tuple[tuple[int, float], ...]]
"""``(dimension, ((source dimension, weight), ...))``, see
:attr:`EnsembleWorldModelConfig.tied_changes`."""


def _check_ties(ties: tuple[TiedChange, ...], obs_dim: int) -> None:
    tied = [i for i, _ in ties]
    if len(set(tied)) != len(tied):
        raise ValueError(f"tied_changes ties a dimension twice: {tied}")
    for position, (i, sources) in enumerate(ties):
        dimensions = [i] + [j for j, _ in sources]
        if not sources or any(not 0 <= d < obs_dim for d in dimensions):
            raise ValueError(
                f"tied change of dimension {i} must name at least one source, all within "
                f"0..{obs_dim - 1}: got {sources}"
            )
        later = set(tied[position:])
        if any(j in later for j, _ in sources):
            raise ValueError(
                f"tied change of dimension {i} reads a dimension tied at or after it: list "
                "each tie after the ties of its sources"
            )


def _check_disjoint_groups(
    groups: tuple[tuple[int, ...], ...],
    obs_dim: int,
    name: str,
    at_least: tuple[int, str] = (1, "one dimension"),
) -> None:
    """Refuse ``groups`` (of a config's ``name``) that are too small, leave the observation or
    share a dimension."""
    minimum, words = at_least
    members = [d for group in groups for d in group]
    if any(len(group) < minimum for group in groups) or any(not 0 <= d < obs_dim for d in members):
        raise ValueError(f"each {name} needs at least {words} within 0..{obs_dim - 1}: {groups}")
    if len(set(members)) != len(members):
        raise ValueError(f"{name}s must not share dimensions: {groups}")


def _check_moving_groups(
    groups: tuple[tuple[int, ...], ...], ties: tuple[TiedChange, ...], obs_dim: int
) -> None:
    _check_disjoint_groups(groups, obs_dim, "moving group")
    tied = sorted({d for group in groups for d in group} & {i for i, _ in ties})
    if tied:
        raise ValueError(
            f"dimensions {tied} are tied (their change is derived): take them out of the "
            "moving groups and gate their sources instead"
        )


def group_membership(groups: tuple[tuple[int, ...], ...], obs_dim: int) -> torch.Tensor:
    """``(D, groups)``: 1 where a dimension belongs to a group."""
    membership = torch.zeros(obs_dim, len(groups))
    for group, dimensions in enumerate(groups):
        membership[list(dimensions), group] = 1.0
    return membership


def change_map(config: EnsembleWorldModelConfig) -> torch.Tensor:
    """``(D, D)`` matrix taking predicted changes to changes with the ties applied
    (``change @ map``): a free dimension keeps its column of the identity, a tied one the
    weighted sum of its sources' columns, composed in the order of the ties."""
    mapping = torch.eye(config.obs_dim)
    for i, sources in config.tied_changes:
        column = torch.zeros(config.obs_dim)
        for j, weight in sources:
            column += weight * mapping[:, j]
        mapping[:, i] = column
    return mapping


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

    change_map: torch.Tensor
    unit_membership: torch.Tensor
    """``(D, groups)``: 1 where a dimension belongs to a unit vector."""
    moving_membership: torch.Tensor
    """``(D, groups)``: 1 where a dimension belongs to a moving group."""

    def __init__(self, config: EnsembleWorldModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        sizes = [2 * c.obs_dim + c.chunk_steps * c.action_dim] + [c.hidden_dim] * c.layers
        self.hidden = nn.ModuleList(
            EnsembleLinear(c.members, a, b) for a, b in itertools.pairwise(sizes)
        )
        outputs = c.chunk_steps * (c.obs_dim + len(c.moving_groups))
        self.out = EnsembleLinear(c.members, c.hidden_dim, outputs)
        self.linear = EnsembleLinear(c.members, sizes[0], outputs) if c.linear_path else None
        # Derived from the config, so not saved with the weights.
        self.register_buffer("change_map", change_map(c), persistent=False)
        self.register_buffer(
            "unit_membership", group_membership(c.unit_vectors, c.obs_dim), persistent=False
        )
        self.register_buffer(
            "moving_membership", group_membership(c.moving_groups, c.obs_dim), persistent=False
        )

    def forward(
        self, obs: torch.Tensor, velocity: torch.Tensor, actions: torch.Tensor
    ) -> torch.Tensor:
        """Normalised change of each member over each step of the chunk, followed by the
        step's logits of the moving groups, ``(members, N, chunk_steps * (D + groups))``, from
        ``(members, N, .)`` (the chunk's actions flattened)."""
        inputs = torch.cat([obs, velocity, actions], dim=-1)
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

    Implements :class:`ups.imagine.protocols.UncertainState` and
    :class:`~ups.imagine.protocols.SelectableState`.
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

    def select(self, samples: Sequence[int]) -> EnsembleState:
        index = torch.as_tensor(list(samples), dtype=torch.long)
        return EnsembleState(self.previous[index], self.current[index], self.disagreement[index])

    @property
    def uncertainty(self) -> npt.NDArray[np.float64]:
        """:attr:`disagreement` as the proposer records it
        (:class:`ups.imagine.protocols.UncertainState`)."""
        return self.disagreement.numpy().astype(np.float64)


def ensemble_transition(
    network: EnsembleDynamics,
    scales: Scales,
    previous: torch.Tensor,
    current: torch.Tensor,
    actions: torch.Tensor,
) -> torch.Tensor:
    """Each member's next ``chunk_steps`` observations ``(members, N, chunk_steps, D)`` from raw
    ``(members, N, D)`` observations and the chunk's actions ``(members, N, chunk_steps, A)``."""
    return gated_transition(network, scales, previous, current, actions)[0]


def gated_transition(
    network: EnsembleDynamics,
    scales: Scales,
    previous: torch.Tensor,
    current: torch.Tensor,
    actions: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`ensemble_transition` and the logits that each moving group moves at each step,
    ``(members, N, chunk_steps, groups)``, which training compares with what really moved."""
    obs_scale = torch.from_numpy(scales.obs.scale)
    obs_offset = torch.from_numpy(scales.obs.offset)
    delta_std = torch.from_numpy(scales.delta_std)
    normalised_actions = (actions - torch.from_numpy(scales.action.offset)) * torch.from_numpy(
        scales.action.scale
    )
    change: torch.Tensor = network(
        (current - obs_offset) * obs_scale,
        (current - previous) / delta_std,
        normalised_actions.flatten(-2),
    )
    outputs = change.reshape(*change.shape[:-1], actions.shape[-2], -1)
    dim = network.config.obs_dim
    change, logits = outputs[..., :dim] * delta_std, outputs[..., dim:]
    if network.config.moving_groups:
        moving = network.moving_membership
        # a dimension in no group keeps its change (factor 1)
        change = change * (torch.sigmoid(logits) @ moving.T + (1.0 - moving.sum(dim=1)))
    if network.config.tied_changes:
        change = change @ network.change_map
    predicted = current.unsqueeze(-2) + change.cumsum(dim=-2)
    if not network.config.unit_vectors:
        return predicted, logits
    membership = network.unit_membership
    # each dimension's group norm; a dimension in no group gets 0 here and is divided by 1
    norms = ((predicted**2) @ membership).sqrt().clamp_min(1e-6) @ membership.T
    return predicted / (norms + (1.0 - membership.sum(dim=1))), logits


def last_two(current: torch.Tensor, predicted: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The history after a transition: its last two observations, the one before it
    (``current``) standing in for the first when the transition imagined a single step."""
    previous = predicted[..., -2, :] if predicted.shape[-2] > 1 else current
    return previous, predicted[..., -1, :]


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
        """The members' mean, a transition at a time; the generator is unused (the model is
        deterministic)."""
        members = self.config.members
        obs_scale = torch.from_numpy(self.scales.obs.scale)
        previous, current, disagreement = state.previous, state.current, state.disagreement
        decoded = []
        for piece, steps in self._chunks(state, actions):
            predicted = ensemble_transition(
                self.network,
                self.scales,
                previous.expand(members, -1, -1),
                current.expand(members, -1, -1),
                piece.expand(members, -1, -1, -1),
            )[:, :, :steps]
            mean = predicted.mean(dim=0)
            spread = predicted.std(dim=0, correction=0)
            disagreement = disagreement + (spread * obs_scale).norm(dim=-1).sum(dim=-1)
            previous, current = last_two(current, mean)
            decoded.append(mean)
        observations = torch.cat(decoded, dim=1).numpy()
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
        members = self.config.members
        previous = state.previous.expand(members, -1, -1)
        current = state.current.expand(members, -1, -1)
        decoded = []
        for piece, steps in self._chunks(state, actions):
            predicted = ensemble_transition(
                self.network, self.scales, previous, current, piece.expand(members, -1, -1, -1)
            )[:, :, :steps]
            previous, current = last_two(current, predicted)
            decoded.append(predicted)
        return torch.cat(decoded, dim=2).numpy()

    def _chunks(
        self, state: EnsembleState, actions: npt.NDArray[np.floating[Any]]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        """``actions`` ``(K, H, A)``, checked, in whole chunks ``(K, chunk_steps, A)`` with the
        number of real steps in each: a last piece shorter than a chunk repeats its last
        action (:attr:`EnsembleWorldModelConfig.chunk_steps`)."""
        checked = np.asarray(actions, dtype=np.float32)
        expected = (state.batch_size, self.config.action_dim)
        if checked.ndim != 3 or (checked.shape[0], checked.shape[2]) != expected:
            raise ValueError(
                f"actions must have shape ({expected[0]}, H, {expected[1]}), got {checked.shape}"
            )
        inputs, size = torch.from_numpy(checked), self.config.chunk_steps
        for start in range(0, inputs.shape[1], size):
            piece = inputs[:, start : start + size]
            steps = piece.shape[1]
            if steps < size:
                piece = torch.cat([piece, piece[:, -1:].expand(-1, size - steps, -1)], dim=1)
            yield piece, steps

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
