"""The typed configuration of one steering method: proposer, verifier, calibration, resolution.

One :class:`SteeringConfig` says everything :func:`ups.steer.factory.make_steerer` needs to
assemble a steerer, and the command line derives its options from these fields
(:mod:`ups.options`). Each part checks its values when it is built, so a bad one is reported
before any episode runs.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from enum import StrEnum

from ups.config import SettingError, all_of, at_least, one_of, open_unit
from ups.conformal.scores import RULES, Rule
from ups.steer.lookahead import DEFAULT_CONTINUATIONS, LookAheadValue
from ups.verify.config import VerifierConfig


class Method(StrEnum):
    """The closed-loop methods of the paper's steering table."""

    BASE = "base"
    """The base policy alone: execute a uniformly drawn sample."""
    FOREWARN = "forewarn"
    """The uncalibrated verifier: execute the option it picks, or ask for help on "none"."""
    UPS = "ups"
    """Calibrated verification with clarification and interventions."""


class ClarifyMode(StrEnum):
    FREE_TEXT = "free_text"
    """A language-model question, the user's own words, a rewritten instruction (paper IV-C)."""
    STRUCTURED = "structured"
    """The options of the set as a multiple-choice question (KnowNo); no language model."""
    NEVER = "never"
    """Do not ask: a set that stays ambiguous calls for an intervention (an ablation)."""


class InterventionMode(StrEnum):
    SUPERVISED = "supervised"
    """The paper's (Sec. IV-C, Appendix D): the robot runs one of its samples, drawn at random,
    while a person watches; they take over where it goes wrong and hand back once that is
    undone. A sample that would have succeeded costs no human step."""
    TELEOPERATED = "teleoperated"
    """The person completes the whole phase from its start (the robot does not try)."""


SIMULATOR = "simulator"
"""The world model that imagines by executing in the task's simulator (no model error)."""
LEARNED = "learned"
"""A trained world model (the task's shipped one, or ``world_model_dir``)."""


@dataclass(frozen=True)
class ProposerConfig:
    k: int = field(default=10, metadata={"help": "policy samples per phase"})
    horizons: tuple[tuple[str, int], ...] = field(
        default=(), metadata={"help": "steps per phase, e.g. grasp=64,place=96 (empty: the task's)"}
    )
    world_model: str = field(
        default=LEARNED, metadata={"help": "learned (trained model) | simulator (no model error)"}
    )
    policy_dir: str = field(
        default="", metadata={"help": "policy checkpoint directory (empty: the shipped one)"}
    )
    world_model_dir: str = field(
        default="", metadata={"help": "learned world-model directory (empty: the shipped one)"}
    )
    oracle: bool = field(
        default=True,
        metadata={"help": "replay every sample in the simulator to know its real outcome"},
    )
    lookahead: int = field(
        default=DEFAULT_CONTINUATIONS,
        metadata={
            "help": "futures per sample imagined through the next phase, to choose which sample "
            "of UPS's chosen option runs (and which one the calibration annotator executes) by "
            "what it leaves possible there (0: a sample drawn at random, the paper's)"
        },
    )
    lookahead_value: str = field(
        default=LookAheadValue.MEAN.value,
        metadata={
            "help": "what a sample's futures are worth to look-ahead: mean (the mean probability "
            "of their options) | reach (the probability of the distinct options they reach)"
        },
    )
    condition: str = field(
        default="nominal",
        metadata={"help": "deployment condition of the simulated environment (the task's)"},
    )

    def __post_init__(self) -> None:
        at_least("k", self.k, 1)
        at_least("lookahead", self.lookahead, 0)
        one_of("lookahead_value", self.lookahead_value, [v.value for v in LookAheadValue])
        for phase, steps in self.horizons:
            if steps < 1:
                raise SettingError("horizons", f"{phase}={steps}", "every horizon must be >= 1")
        if not self.world_model:
            raise SettingError("world_model", self.world_model, "name a world model")


GROUND_TRUTHS: tuple[str, ...] = ("imagined", "real")


@dataclass(frozen=True)
class CalibrationConfig:
    epsilon: float = field(
        default=0.15, metadata={"help": "error budget; the coverage target is 1 - epsilon"}
    )
    rule: Rule = field(default="ups", metadata={"help": f"coverage rule: {' | '.join(RULES)}"})
    calibrate_on: str = field(
        default="imagined",
        metadata={
            "help": "ground truth of the calibration episodes: imagined (the annotator's labels "
            "of the imagined outcomes, the paper) | real (each sample's real outcome, recorded "
            "by an oracle; covers real outcomes when the world model errs)"
        },
    )

    def __post_init__(self) -> None:
        open_unit("epsilon", self.epsilon)
        one_of("rule", self.rule, RULES)
        one_of("calibrate_on", self.calibrate_on, GROUND_TRUTHS)


@dataclass(frozen=True)
class ResolutionConfig:
    clarify: ClarifyMode = field(
        default=ClarifyMode.FREE_TEXT, metadata={"help": "how the robot asks the user"}
    )
    max_rounds: int = field(
        default=2, metadata={"help": "free-text rounds before the multiple-choice fallback"}
    )
    intervention: InterventionMode = field(
        default=InterventionMode.SUPERVISED,
        metadata={
            "help": "how a person intervenes when only 'none' is left: supervised (a random "
            "sample runs, they correct it where it fails) | teleoperated (they do the phase)"
        },
    )
    teleoperated_phases: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "phases a person does themselves whenever they are asked to intervene, "
            "whatever --intervention says, comma-separated (e.g. a grasp the robot cannot "
            "reach: supervised, the records show the person finishing it from wherever the "
            "sample stopped, never the reach a residual would have to learn)"
        },
    )
    uncertainty_gate: float = field(
        default=0.0,
        metadata={
            "help": "ask for an intervention, without consulting the verifier, when a sample's "
            "world-model uncertainty reaches this value (0: never; `ups bench sim` reports the "
            "threshold calibrated against real outcomes)"
        },
    )

    def __post_init__(self) -> None:
        one_of("clarify", self.clarify, [m.value for m in ClarifyMode])
        object.__setattr__(self, "clarify", ClarifyMode(self.clarify))
        one_of("intervention", self.intervention, [m.value for m in InterventionMode])
        object.__setattr__(self, "intervention", InterventionMode(self.intervention))
        at_least("max_rounds", self.max_rounds, 0)
        at_least("uncertainty_gate", self.uncertainty_gate, 0.0)

    def check_phases(self, phases: Collection[str]) -> None:
        """The phases named here are the task's (checked where the task is known)."""
        if self.teleoperated_phases:
            all_of("teleoperated_phases", self.teleoperated_phases, tuple(phases))


@dataclass(frozen=True)
class SteeringConfig:
    method: Method = field(default=Method.UPS, metadata={"help": "base | forewarn | ups"})
    proposer: ProposerConfig = field(default_factory=ProposerConfig)
    verifier: VerifierConfig = field(default_factory=VerifierConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    resolution: ResolutionConfig = field(default_factory=ResolutionConfig)

    def __post_init__(self) -> None:
        one_of("method", self.method, [m.value for m in Method])
        object.__setattr__(self, "method", Method(self.method))
