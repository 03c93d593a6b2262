"""One way to build a steerer: :func:`make_steerer` from a :class:`SteeringConfig` and a task.

The benchmark, the demo, the tests and the command line all assemble their steerers here. A
task reaches this module only through the two small protocols below (what steering needs from
a task), so the steering package never imports a task.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from ups.conformal.predictors import ForewarnPredictor, SequenceConformalPredictor
from ups.imagine.mixture import PolicyMix
from ups.imagine.protocols import Narrator, Policy, WorldModel
from ups.outcomes import TaskOutcomes, realised_scores
from ups.steer.clarifiers import Clarifier, FreeTextClarifier, StructuredClarifier
from ups.steer.config import SIMULATOR, ClarifyMode, Method, ProposerConfig, SteeringConfig
from ups.steer.environment import SteeringEnv
from ups.steer.lookahead import LookAheadValue
from ups.steer.steerer import Steerer, SteeringEvent, Verifier
from ups.steer.supervision import DeviationMonitor, Expert, Human
from ups.types import ScoredEpisode
from ups.verify.backends.base import Backend
from ups.verify.scores import ScoreFunction


class TaskWorld(Protocol):
    """The simulated (or real) side of a task: what steering runs on."""

    @property
    def world_model_kinds(self) -> tuple[str, ...]: ...

    @property
    def conditions(self) -> tuple[str, ...]: ...

    def steering_env(
        self, horizons: Mapping[str, int] | None = None, condition: str = "nominal"
    ) -> SteeringEnv: ...

    def narrator(self) -> Narrator: ...

    def policy(self, directory: str = "") -> Policy: ...

    def world_model(self, kind: str, directory: str = "") -> WorldModel[Any]: ...

    def deviation_monitor(self, intent: str) -> DeviationMonitor: ...

    def human_expert(self, intent: str) -> Expert: ...


class SteerableTask(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def outcomes(self) -> TaskOutcomes: ...

    def simulated(self) -> TaskWorld:
        """The task's simulated side (an error for a task without one)."""
        ...


@dataclass(frozen=True)
class SteeringParts:
    """The pieces several steerers of one run share: build them once, steer many methods."""

    env: SteeringEnv
    policy: Policy
    world_model: WorldModel[Any]
    narrator: Narrator
    outcomes: TaskOutcomes
    oracle: WorldModel[Any] | None
    """The simulator replaying every sample's plan (real outcomes), if asked for."""
    mix: PolicyMix | None = None
    """Draw the proposals from several policies (after learning); ``policy`` stays the base
    policy interventions are shadowed with."""
    human: Callable[[str], Human] | None = None
    """The person who supervises a sample for a user intent (supervised interventions)."""


def make_parts(proposer: ProposerConfig, task: SteerableTask) -> SteeringParts:
    world = task.simulated()
    if proposer.world_model not in world.world_model_kinds:
        raise ValueError(
            f"task {task.name} has no world model '{proposer.world_model}' "
            f"(it has {', '.join(world.world_model_kinds)})"
        )
    if proposer.condition not in world.conditions:
        raise ValueError(
            f"task {task.name} has no deployment condition '{proposer.condition}' "
            f"(it has {', '.join(world.conditions)})"
        )
    # The simulator world model already imagines the real outcome: no replay needed.
    replay = proposer.oracle and proposer.world_model != SIMULATOR
    return SteeringParts(
        env=world.steering_env(dict(proposer.horizons) or None, proposer.condition),
        policy=world.policy(proposer.policy_dir),
        world_model=world.world_model(proposer.world_model, proposer.world_model_dir),
        narrator=world.narrator(),
        outcomes=task.outcomes,
        oracle=world.world_model(SIMULATOR) if replay else None,
        human=lambda intent: Human(world.deviation_monitor(intent), world.human_expert(intent)),
    )


def open_verifier_backend(llm: str, cache: Path | None = None) -> Backend:
    """The backend ``llm`` with every call going through the response cache at ``cache``."""
    from ups.verify.backends.spec import open_backend
    from ups.verify.cache import CacheMode, cached

    return cached(open_backend(llm), cache, CacheMode.READ_WRITE)


def _clarifier(mode: ClarifyMode, backend: Backend) -> Clarifier | None:
    if mode is ClarifyMode.FREE_TEXT:
        return FreeTextClarifier(backend)
    if mode is ClarifyMode.STRUCTURED:
        return StructuredClarifier()
    return None


def make_steerer(
    config: SteeringConfig,
    task: SteerableTask,
    *,
    calibration: Sequence[ScoredEpisode] = (),
    parts: SteeringParts | None = None,
    backend: Backend | None = None,
    score: ScoreFunction | None = None,
    observer: Callable[[SteeringEvent], None] | None = None,
) -> Steerer:
    """The steerer of ``config.method`` on ``task``.

    UPS needs ``calibration``: episodes scored with the steering score function on the same
    verifier, from which q-hat is computed. ``parts`` reuses already built components;
    ``backend`` an already opened verifier backend (default: ``config.verifier.llm`` through
    the default response cache); ``score`` a score function of the user's own in place of
    ``config.verifier.score`` (free-text questions still come from ``backend``).
    """
    parts = parts or make_parts(config.proposer, task)
    verifier = None
    if config.method is not Method.BASE:
        from ups.verify.scores import score_function

        backend = backend or open_verifier_backend(config.verifier.llm)
        if config.method is Method.FOREWARN:
            verifier = Verifier(score or score_function("forewarn", backend), ForewarnPredictor())
        else:
            if not calibration:
                raise ValueError(
                    "UPS steers with a calibrated threshold: pass the scored calibration episodes"
                )
            if config.calibration.calibrate_on == "real":
                calibration = realised_scores(calibration, task.outcomes)
            predictor = SequenceConformalPredictor(
                config.calibration.epsilon, config.calibration.rule
            ).fit(calibration)
            verifier = Verifier(
                score or score_function(config.verifier.score, backend, config.verifier.settings()),
                predictor,
                _clarifier(config.resolution.clarify, backend),
            )
    return Steerer(
        env=parts.env,
        policy=parts.policy,
        world_model=parts.world_model,
        narrator=parts.narrator,
        outcomes=parts.outcomes,
        verifier=verifier,
        method=config.method,
        k=config.proposer.k,
        max_rounds=config.resolution.max_rounds,
        uncertainty_gate=config.resolution.uncertainty_gate,
        intervention=config.resolution.intervention,
        teleoperated_phases=config.resolution.teleoperated_phases,
        human=parts.human,
        oracle=parts.oracle,
        observer=observer,
        mix=parts.mix,
        lookahead=config.proposer.lookahead,
        lookahead_value=LookAheadValue(config.proposer.lookahead_value),
    )
