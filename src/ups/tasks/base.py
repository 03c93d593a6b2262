"""What a task is to the rest of the code: one :class:`Task` value per task.

A task is named, has phases whose outcomes it can narrate (:class:`~ups.outcomes.TaskOutcomes`),
an instruction table with its calibration / test protocol, and the paper's figures on how often
its policy could not achieve an intent (which the narration-level benchmark's outcome model
reproduces). A *simulated* task adds a :class:`SimulatedTask`: an environment the steering loop
can drive, a narrator of its observations, its trained models and training pipeline, and its
commands. Everything about a task lives in its own folder under ``ups/tasks/``; the generic
packages never import it, and benchmarks reach it through the registry (:func:`ups.tasks.get`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ups.config import open_unit
from ups.outcomes import TaskOutcomes
from ups.tasks.instructions import Instruction, Split, SplitSpec, split_instructions
from ups.verify.adaptation.grammar import Phrasebook

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt
    import typer

    from ups.imagine.protocols import Narrator, Policy, WorldModel
    from ups.learn.dagger import InteractiveEnv
    from ups.runs import Step
    from ups.steer.environment import SteeringEnv
    from ups.steer.supervision import DeviationMonitor, Expert
    from ups.world_models.fidelity import PhaseFidelity


@dataclass(frozen=True)
class IncapabilityTarget:
    """How often no sample of a phase achieves a given intent (the paper's Appendix C)."""

    rate: float
    success_weight: float
    """Mean probability of one mode's success outcome (or of the neutral success)."""

    def __post_init__(self) -> None:
        open_unit("rate", self.rate)
        open_unit("success_weight", self.success_weight)


class Renderer(ABC):
    """Draws a picture of a low-dimensional observation (a real or an imagined state)."""

    @abstractmethod
    def render(self, low_dim: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.uint8]:
        """An ``(H, W, 3)`` uint8 image."""

    @abstractmethod
    def close(self) -> None: ...


@dataclass(frozen=True)
class FidelityMeasure:
    """Imagined against real outcomes of one world model, per phase (see
    :mod:`ups.world_models.fidelity`)."""

    world_model: str
    policy: str
    held_out: str
    replay: list[PhaseFidelity]
    """Recorded held-out actions imagined open loop."""
    proposals: list[PhaseFidelity]
    """Interleaved proposals executed in the simulator: what steering relies on."""

    def proposal_agreement(self) -> float:
        """Narration agreement of proposals, over the cases of all phases."""
        cases = sum(p.cases for p in self.proposals)
        agreeing = sum(p.narration.agreed for p in self.proposals)
        return agreeing / cases if cases else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "world_model": self.world_model,
            "policy": self.policy,
            "held_out": self.held_out,
            "replay": [r.to_dict() for r in self.replay],
            "proposals": [r.to_dict() for r in self.proposals],
        }


class SimulatedTask(ABC):
    """What a task with a simulator adds: everything the steering loop, the benchmarks and
    the training pipeline need from it. Implementations import their simulator lazily, so
    that registering a task costs nothing."""

    world_model_kinds: tuple[str, ...] = ("learned", "simulator")
    """World models ``world_model`` can open: ``learned`` (a trained model, whatever its
    class), ``simulator`` (imagines by executing)."""

    conditions: tuple[str, ...] = ("nominal",)
    """Deployment conditions ``steering_env`` can run: ``nominal`` is the training
    distribution; a task may add regimes its base policy was not trained for (where learning
    from interventions is needed)."""

    @property
    @abstractmethod
    def horizons(self) -> Mapping[str, int]:
        """Default steps of the plans proposed per phase."""

    @abstractmethod
    def steering_env(
        self, horizons: Mapping[str, int] | None = None, condition: str = "nominal"
    ) -> SteeringEnv:
        """A fresh environment for the steering loop (``None``: the default horizons), in one
        of :attr:`conditions`."""

    @abstractmethod
    def narrator(self) -> Narrator: ...

    # ------------------------------------------------------------------ DAgger baselines
    trajectory_steps: int = 400
    """Step limit of one trajectory collected step by step (the DAgger baselines)."""

    @abstractmethod
    def interactive_env(self, condition: str = "nominal") -> InteractiveEnv:
        """The simulator stepped one action at a time, for the DAgger collection loop."""

    @abstractmethod
    def human_expert(self, intent: str) -> Expert:
        """The simulated human's controller for ``intent`` (takes over from any state)."""

    @abstractmethod
    def deviation_monitor(self, intent: str) -> DeviationMonitor:
        """HG-DAgger's simulated human: when the robot deviates from ``intent``, from
        privileged simulator state, and when that is resolved."""

    @abstractmethod
    def shipped_ensemble(self) -> tuple[tuple[Path, ...], float]:
        """EnsembleDAgger's shipped members besides the shipped policy, and the threshold
        calibrated for that ensemble on the task's default demonstrations."""

    @abstractmethod
    def ensemble_threshold(
        self, members: Sequence[Policy], demos: Path, alpha: float, seed: int
    ) -> float:
        """EnsembleDAgger's threshold: the (1 - alpha) conformal quantile of the members'
        disagreement on the demonstration states in ``demos``."""

    @abstractmethod
    def policy(self, directory: str = "") -> Policy:
        """The policy saved in ``directory``, or the shipped one (``""``)."""

    @abstractmethod
    def world_model(self, kind: str, directory: str = "") -> WorldModel[Any]:
        """A world model of ``kind`` (see :attr:`world_model_kinds`); a learned one from
        ``directory``, or the shipped one (``""``)."""

    @abstractmethod
    def renderer(self, size: int) -> Renderer: ...

    @abstractmethod
    def shipped_models(self) -> Mapping[str, Path]:
        """The folders of the shipped learned models: ``policy`` and ``world_model``."""

    @abstractmethod
    def shipped_episodes(self) -> Path:
        """Folder of the shipped labelled benchmark episodes (``calibration.jsonl``,
        ``test.jsonl`` and their ``manifest.json``)."""

    @abstractmethod
    def shipped_fidelity(self) -> dict[str, Any] | None:
        """The measured fidelity of the shipped world model (``ups task ... fidelity``), if
        it was shipped."""

    @abstractmethod
    def commands(self) -> typer.Typer:
        """The task's own commands (``ups task <name> ...``)."""

    @abstractmethod
    def pipeline_steps(self, root: Path, quick: bool, progress: bool) -> list[Step]:
        """Every training stage from nothing to the models the benchmark uses, under ``root``
        (``ups reproduce sim``); ``quick``: a toy scale that runs in minutes."""

    @abstractmethod
    def trained_ensemble(self, root: Path) -> tuple[tuple[str, ...], str]:
        """EnsembleDAgger's members the pipeline trained under ``root`` (besides the policy),
        and the demonstrations their threshold is calibrated on."""

    @abstractmethod
    def trained_models(
        self, root: Path, finished: Mapping[str, Mapping[str, Any]]
    ) -> tuple[str, str]:
        """The policy and world-model directories the finished pipeline steps (their records
        by step name) produced under ``root``."""


@dataclass(frozen=True)
class Task:
    """Everything the generic code needs to know about one task."""

    name: str
    title: str
    """What it is, in a few words, for reports."""
    outcomes: TaskOutcomes
    instructions: tuple[Instruction, ...]
    splits: SplitSpec
    """The paper's per-category split sizes for this task."""
    incapability: Mapping[str, IncapabilityTarget] = field(hash=False)
    """Per phase: how often the paper's policy could not achieve an intent."""
    simulation: SimulatedTask | None = field(default=None, hash=False, compare=False)
    phrasebook: Phrasebook | None = field(default=None, hash=False, compare=False)
    """How the task's users phrase instructions: what the adapted verifier is trained on."""

    def __post_init__(self) -> None:
        if set(self.incapability) != set(self.outcomes.names):
            raise ValueError(
                f"task {self.name}: incapability targets for {sorted(self.incapability)}, "
                f"phases {list(self.outcomes.names)}"
            )
        wrong = [i.index for i in self.instructions if i.task != self.name]
        if wrong:
            raise ValueError(f"task {self.name}: instructions {wrong} belong to another task")
        for instruction in self.instructions:
            for intent in instruction.plausible_intents:
                self.outcomes.check_intent(intent)

    @property
    def phases(self) -> tuple[str, ...]:
        return self.outcomes.names

    def split(self, seed: int, spec: SplitSpec | None = None) -> dict[Split, list[Instruction]]:
        """Calibration and test instructions (the task's paper split unless ``spec``)."""
        return split_instructions(self.instructions, spec or self.splits, seed)

    def simulated(self) -> SimulatedTask:
        """The simulated side of the task, or a clear error for a narration-only one."""
        if self.simulation is None:
            raise ValueError(
                f"task {self.name} has no simulator (it is narration-only); use a simulated "
                "task for this command"
            )
        return self.simulation
