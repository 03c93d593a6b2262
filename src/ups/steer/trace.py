"""Structured traces of steering executions.

Every task execution writes one :class:`ExecutionTrace`: per phase the instruction, the options
and their probabilities, the prediction set, every clarification round, the decision, the plan
that was executed (or the intervention that replaced it) and the real outcome. All closed-loop
tables and figures are computed from these traces alone, so they can be recomputed, audited and
compared without rerunning a robot.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ups.imagine.protocols import Narration
from ups.steer.lookahead import LookAhead
from ups.types import Decision, DecisionKind, PredictionSet, Query
from ups.verify.conversation import Usage


@dataclass(frozen=True)
class ClarificationRound:
    """One question to the user and what came of it."""

    question: str
    answer: str
    instruction: str
    """The instruction after rewriting it from the answer."""
    probs: tuple[float, ...]
    prediction_set: PredictionSet
    structured: bool = False
    """True for the multiple-choice fallback (the user picked from the listed options)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "question": self.question,
            "answer": self.answer,
            "instruction": self.instruction,
            "probs": list(self.probs),
            "prediction_set": self.prediction_set.to_dict(),
            "structured": self.structured,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ClarificationRound:
        return cls(
            question=data["question"],
            answer=data["answer"],
            instruction=data["instruction"],
            probs=tuple(data["probs"]),
            prediction_set=PredictionSet.from_dict(data["prediction_set"]),
            structured=bool(data.get("structured", False)),
        )


@dataclass(frozen=True)
class PhaseTrace:
    """One verifier call of an execution, from proposal to real outcome."""

    phase: str
    query: Query
    """Options as first scored, under the instruction in force when the phase began."""
    probs: tuple[float, ...]
    prediction_set: PredictionSet
    decision: Decision
    """The final decision, after any clarification."""
    rounds: tuple[ClarificationRound, ...] = ()
    executed_sample: int | None = None
    """Index of the policy sample whose plan ran on the robot (None when a human took over)."""
    steps: int = 0
    """Robot steps spent in this phase."""
    actions: tuple[tuple[float, ...], ...] = ()
    """The actions the robot executed in this phase (the plan's, or the human's)."""
    intervention_steps: int = 0
    """Steps during which the human was in control."""
    real_outcome: Narration | None = None
    """Narration of what really happened (its outcome key and sentence)."""
    sample_outcomes: tuple[str, ...] | None = None
    """Outcome key of the real outcome of every sample's plan, when a simulator can replay
    them (evaluation only)."""
    sample_sources: tuple[str, ...] | None = None
    """Which policy drew each sample, when the proposals mixed several (after learning: the
    combined and the base policy)."""
    usage: Usage = field(default_factory=Usage, hash=False)
    """Verifier calls and tokens spent on this phase (scoring and clarification)."""
    verifier_error: str = ""
    """Why the verifier produced no scores, if it did not (the robot then asked for help)."""
    uncertainty_gated: bool = False
    """The world model's uncertainty reached the gate, so a person took the phase unscored."""
    lookahead: LookAhead | None = None
    """How the executed sample was chosen by its imagined future, when look-ahead chose it."""

    @property
    def intervened(self) -> bool:
        return self.decision.kind is DecisionKind.INTERVENE

    def to_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase,
            "query": self.query.to_dict(),
            "probs": list(self.probs),
            "prediction_set": self.prediction_set.to_dict(),
            "decision": self.decision.to_dict(),
            "rounds": [r.to_dict() for r in self.rounds],
            "executed_sample": self.executed_sample,
            "steps": self.steps,
            "actions": [list(a) for a in self.actions],
            "intervention_steps": self.intervention_steps,
            "real_outcome": None if self.real_outcome is None else self.real_outcome.to_dict(),
            "sample_outcomes": None if self.sample_outcomes is None else list(self.sample_outcomes),
            "sample_sources": None if self.sample_sources is None else list(self.sample_sources),
            "usage": self.usage.to_dict(),
            "verifier_error": self.verifier_error,
            "uncertainty_gated": self.uncertainty_gated,
            "lookahead": None if self.lookahead is None else self.lookahead.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PhaseTrace:
        outcomes = data.get("sample_outcomes")
        sources = data.get("sample_sources")
        real = data.get("real_outcome")
        lookahead = data.get("lookahead")
        return cls(
            phase=data["phase"],
            query=Query.from_dict(data["query"]),
            probs=tuple(data["probs"]),
            prediction_set=PredictionSet.from_dict(data["prediction_set"]),
            decision=Decision.from_dict(data["decision"]),
            rounds=tuple(ClarificationRound.from_dict(r) for r in data.get("rounds", ())),
            executed_sample=data.get("executed_sample"),
            steps=int(data.get("steps", 0)),
            actions=tuple(tuple(a) for a in data.get("actions", ())),
            intervention_steps=int(data.get("intervention_steps", 0)),
            real_outcome=None if real is None else Narration.from_dict(real),
            sample_outcomes=None if outcomes is None else tuple(outcomes),
            sample_sources=None if sources is None else tuple(sources),
            usage=Usage.from_dict(data.get("usage", {})),
            verifier_error=data.get("verifier_error", ""),
            uncertainty_gated=bool(data.get("uncertainty_gated", False)),
            lookahead=None if lookahead is None else LookAhead.from_dict(lookahead),
        )


@dataclass(frozen=True)
class ExecutionTrace:
    """One task execution by one method."""

    execution_id: str
    task: str
    method: str
    instruction: str
    category: str
    """The instruction's category (straightforward / ambiguous)."""
    user_intent: str
    """The simulated user's hidden intent; revealed to the system only through answers."""
    phases: tuple[PhaseTrace, ...]
    success: bool
    """Whether the final real state achieves the user's intent."""
    final_outcome: Narration
    metadata: Mapping[str, Any] = field(default_factory=dict, hash=False)

    @property
    def total_steps(self) -> int:
        return sum(p.steps for p in self.phases)

    @property
    def intervention_steps(self) -> int:
        return sum(p.intervention_steps for p in self.phases)

    @property
    def questions(self) -> int:
        return sum(len(p.rounds) for p in self.phases)

    @property
    def intervened(self) -> bool:
        return any(p.intervened for p in self.phases)

    def to_dict(self) -> dict[str, Any]:
        return {
            "execution_id": self.execution_id,
            "task": self.task,
            "method": self.method,
            "instruction": self.instruction,
            "category": self.category,
            "user_intent": self.user_intent,
            "phases": [p.to_dict() for p in self.phases],
            "success": self.success,
            "final_outcome": self.final_outcome.to_dict(),
            "metadata": dict(self.metadata),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ExecutionTrace:
        return cls(
            execution_id=data["execution_id"],
            task=data["task"],
            method=data["method"],
            instruction=data["instruction"],
            category=data["category"],
            user_intent=data["user_intent"],
            phases=tuple(PhaseTrace.from_dict(p) for p in data["phases"]),
            success=bool(data["success"]),
            final_outcome=Narration.from_dict(data["final_outcome"]),
            metadata=dict(data.get("metadata", {})),
        )
