"""The three swappable stages in front of the verifier: policy, world model, narrator.

Each is a small protocol so that a user can bring their own (a VLA instead of the diffusion
policy, a video world model instead of the latent one, a VLM narrator) without touching the rest
of the pipeline. Randomness always comes in as an explicit ``numpy.random.Generator``: K samples
drawn twice with equally seeded generators are identical, whatever framework sits behind.

Array conventions (numpy, float32 or float64):
- an observation vector has shape ``(D,)``; an observation history ``(To, D)``, oldest first;
- an action chunk has shape ``(Ha, A)``; a plan of T steps ``(T, A)``;
- a leading ``B`` or ``K`` axis batches independent samples.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, Self, TypeVar, runtime_checkable

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Observation:
    """What the robot perceives at one time step.

    ``low_dim`` is the flat vector policies and world models consume (its layout is defined by
    the task). ``sim_state`` is the simulator's full state when the observation comes from a
    simulator (used by the simulator-as-world-model); ``images`` maps camera names to HxWx3
    uint8 frames when cameras are enabled.
    """

    low_dim: npt.NDArray[np.floating[Any]]
    sim_state: npt.NDArray[np.float64] | None = None
    images: Mapping[str, npt.NDArray[np.uint8]] = field(default_factory=dict, hash=False)


@runtime_checkable
class Policy(Protocol):
    """A generative policy over action chunks (diffusion policy, VLA, ...)."""

    @property
    def obs_horizon(self) -> int:
        """Number of past observations ``To`` the policy conditions on."""
        ...

    @property
    def action_horizon(self) -> int:
        """Number of actions ``Ha`` of each chunk that are meant to be executed."""
        ...

    def sample(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.floating[Any]]:
        """Draw ``k`` action chunks per observation history, in one batched call.

        ``obs_history`` has shape ``(B, To, D)``; the result has shape ``(B, k, Ha, A)``.
        """
        ...


@runtime_checkable
class SeededPolicy(Policy, Protocol):
    """A policy whose chunks are a deterministic function of an explicit noise draw.

    A diffusion policy sampled with DDIM at ``eta = 0`` or a flow-matching policy is one: the
    initial noise of a sample decides which of the policy's modes it follows. That makes a
    proposal's noise sequence a plan that can be executed *with feedback*: the robot replays
    the same noise on its real observations, so the chosen sample keeps its behaviour while
    the policy corrects for what the world model got wrong (see
    :func:`ups.imagine.interleave.realise`). Policies without this interface are executed
    open loop, action by action.
    """

    @property
    def noise_shape(self) -> tuple[int, ...]:
        """Shape of the noise of one chunk of one sample."""
        ...

    def sample_from_noise(
        self, obs_history: npt.NDArray[np.floating[Any]], noise: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.floating[Any]]:
        """Chunks ``(B, Ha, A)`` for histories ``(B, To, D)`` and noises ``(B, *noise_shape)``.

        ``sample(h, 1, g)[:, 0]`` equals ``sample_from_noise(h, g.standard_normal((B,
        *noise_shape)))``: the two interfaces draw the same plans from the same generator.
        """
        ...


@runtime_checkable
class StepAdjustedPolicy(Policy, Protocol):
    """A policy whose chunk is a plan that is adjusted one action at a time as it runs.

    A correction learned from interventions pairs each action with the observation of its own
    step (the person acted on what was in front of them), not with the one the chunk was drawn
    from. Applied at the chunk's start it acts on an observation up to ``Ha - 1`` steps old,
    which on a reach is centimetres, so every executor (the runner, the proposer, the steering
    loop) adjusts each action (:func:`adjusted`) with the latest observation, real or imagined,
    right before it is taken. ``sample`` and ``sample_from_noise`` return the
    unadjusted plan.
    """

    def adjust(
        self, observations: npt.NDArray[np.floating[Any]], actions: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.floating[Any]]:
        """The actions ``(B, A)`` to take at observations ``(B, D)`` in place of ``actions``."""
        ...


def adjusted(
    policy: Policy,
    observations: npt.NDArray[np.floating[Any]],
    actions: npt.NDArray[np.floating[Any]],
) -> npt.NDArray[np.floating[Any]]:
    """``actions`` ``(B, A)`` as ``policy`` takes them at ``observations`` ``(B, D)``: through
    its :meth:`~StepAdjustedPolicy.adjust`, or unchanged for a policy without one."""
    if isinstance(policy, StepAdjustedPolicy):
        return policy.adjust(observations, actions)
    return actions


class WorldState(Protocol):
    """Opaque, batched state of a world model between two imagined chunks."""

    @property
    def batch_size(self) -> int: ...


StateT = TypeVar("StateT", bound=WorldState)


@runtime_checkable
class UncertainState(WorldState, Protocol):
    """A state that knows how unsure its imagination has been (an ensemble's spread).

    Optional: the proposer records it per plan when the world model provides it, so that the
    steering loop and the benchmarks can tell imagined outcomes to trust from ones to doubt.
    """

    @property
    def uncertainty(self) -> npt.NDArray[np.float64]:
        """Shape ``(K,)``, accumulated since :meth:`WorldModel.start`; 0 means certain."""
        ...


@runtime_checkable
class SelectableState(WorldState, Protocol):
    """A state whose imaginations can be picked out and repeated.

    Optional: imagining past the end of a phase (:func:`ups.imagine.interleave.continue_samples`)
    goes on from the state some samples ended in, each as often as it is continued, so the
    world model need not be started again from observations that may not hold all of its
    state (a simulator's exact state, a latent belief).
    """

    def select(self, samples: Sequence[int]) -> Self:
        """The imaginations ``samples`` (indices into the batch, repeats allowed), in order."""
        ...


@runtime_checkable
class WorldModel(Protocol[StateT]):
    """Predicts the outcome of action chunks, batched over K independent samples.

    Generic in its state type, so that each model keeps its own state class; code that takes
    any world model annotates ``WorldModel`` (that is, ``WorldModel[Any]``).
    """

    def start(self, obs_history: list[Observation], k: int) -> StateT:
        """Belief state for ``k`` parallel imaginations from the real observation history."""
        ...

    def imagine(
        self,
        state: StateT,
        actions: npt.NDArray[np.floating[Any]],
        generator: np.random.Generator,
    ) -> tuple[StateT, npt.NDArray[np.floating[Any]]]:
        """Roll ``actions`` (shape ``(K, H, A)``) forward from ``state``.

        Returns the state after the chunk and the imagined low-dimensional observations, shape
        ``(K, H, D)``: row ``t`` is the observation after action ``t``.
        """
        ...


@dataclass(frozen=True)
class ImaginedOutcome:
    """One proposal's imagined (or real) future, as the narrator sees it."""

    observations: npt.NDArray[np.floating[Any]]
    """Low-dimensional observations, shape ``(T, D)``, from the first step of the phase."""
    actions: npt.NDArray[np.floating[Any]]
    """The plan that produced them, shape ``(T, A)``."""
    frames: Mapping[str, npt.NDArray[np.uint8]] = field(default_factory=dict, hash=False)
    """Optional rendered frames per camera, shape ``(T', H, W, 3)``."""
    info: Mapping[str, Any] = field(default_factory=dict, hash=False)


@dataclass(frozen=True)
class Narration:
    """What a narrator says about one outcome: the sentence, and the outcome's key.

    The key names the outcome in the task's outcome table (:mod:`ups.outcomes`); it is what
    labels, simulated users and evaluations reason with. A free-form narrator (a VLM describing
    a video) may have no key to give (``None``); its narrations can then be scored and shown
    but not labelled automatically.
    """

    text: str
    key: str | None = None

    def __post_init__(self) -> None:
        if not self.text.strip():
            raise ValueError("a narration needs a non-empty sentence")

    def to_dict(self) -> dict[str, str | None]:
        return {"key": self.key, "text": self.text}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Narration:
        key = data.get("key")
        return cls(str(data["text"]), None if key is None else str(key))


@runtime_checkable
class Narrator(Protocol):
    """Turns an imagined (or real) outcome of a phase into one narration for the verifier."""

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> Narration: ...
