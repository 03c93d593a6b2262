"""``ups bench clarification``: does free-text clarification resolve ambiguous instructions?

For every ambiguous test instruction of a task (its paper split) and each of its plausible
intents as the simulated user's hidden one: the deciding phase is shown with both intended
outcomes among the options (a failure and "none" too), the verifier scores it, the robot asks
the language model's question, the simulated user answers, the model rewrites the instruction,
and the verifier scores again under the calibrated threshold. Measured:

- whether the first set asks at all (holds several options);
- whether the question names the alternatives (the words of both intents appear in it);
- whether the rewritten instruction's set is a singleton that achieves the user's intent.

The threshold q-hat comes from calibration episodes the same verifier scored (e.g. the
narration benchmark's ``scored/calibration.jsonl``); nothing here is fitted on these questions.
"""

from __future__ import annotations

import json
import random
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ups import tasks
from ups.config import one_of, open_unit
from ups.conformal.predictors import SequenceConformalPredictor
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.tasks.base import Task
from ups.types import Category, Decision, DecisionKind, PredictionSet, Query, ScoredEpisode
from ups.users import SimulatedUser
from ups.verify.backends.base import Backend
from ups.verify.clarify import clarify_free_text
from ups.verify.config import ScoreReadings
from ups.verify.errors import VerifyError
from ups.verify.scores import SCORE_FUNCTIONS, ScoreFunction, score_function


@dataclass(frozen=True)
class ClarificationConfig(ScoreReadings):
    task: str = field(default="", metadata={"help": "a registered task (empty: the first)"})
    score: str = field(
        default="bayesian_intent", metadata={"help": "score function of the verifier"}
    )
    epsilon: float = field(default=0.15, metadata={"help": "error budget of the threshold"})
    seed: int = field(default=0, metadata={"help": "seed of the split and the option order"})

    def __post_init__(self) -> None:
        if not self.task:
            object.__setattr__(self, "task", tasks.names()[0])
        one_of("task", self.task, tasks.names())
        one_of("score", self.score, SCORE_FUNCTIONS)
        open_unit("epsilon", self.epsilon)
        super().__post_init__()


def calibration_mismatch(config: ClarificationConfig, llm: str, manifest: Path) -> str | None:
    """Why a narration run's calibration episodes (its ``manifest``) were not scored the way
    ``config`` scores the test questions, or None when they were: a threshold from one verifier
    setting says nothing about another's scores."""
    recorded = json.loads(manifest.read_text()).get("config", {}).get("verifier")
    if not isinstance(recorded, dict):
        return None  # not scored by a language model through a verifier configuration
    wanted = {
        "llm": llm,
        "score": config.score,
        "value_reading": config.value_reading,
        "intent_reading": config.intent_reading,
    }
    for name, value in wanted.items():
        if name in recorded and recorded[name] != value:
            option = "--" + name.replace("_", "-")
            return f"was scored with {name} {recorded[name]!r}, not {value!r}: pass {option}"
    return None


def _names_both(question: str, task: Task) -> bool:
    words = question.lower()
    return all(side in words for side in task.outcomes.intents)


def deciding_query(task: Task, instruction: str, rng: random.Random) -> Query:
    """The last phase, every outcome shown once in random order: both intents possible."""
    last = task.outcomes.phases[-1]
    shown = list(last.outcomes)
    rng.shuffle(shown)
    return last.query(instruction, shown)


def run_clarification(
    config: ClarificationConfig,
    backend: Backend,
    calibration: Sequence[ScoredEpisode],
    run_dir: Path,
) -> dict[str, Any]:
    """Every case of the task; cases are appended as they finish (resumable). ``calibration``
    holds the task's calibration episodes scored by the same verifier and score function."""
    predictor = SequenceConformalPredictor(config.epsilon).fit(calibration)
    run = RunDir.open(run_dir, kind="bench-clarification", config=asdict(config))
    path = run.file("cases.jsonl")
    done = {r["case"]: r for r in read_records(path)}
    scorer = score_function(config.score, backend, config.settings())
    task = tasks.get(config.task)
    ambiguous = [i for i in task.split(config.seed)["test"] if i.category is Category.AMBIGUOUS]
    for number, instruction in enumerate(dict.fromkeys(ambiguous)):
        for intent in instruction.plausible_intents:
            case = f"{task.name}/{number:03d}/{intent}"
            if case in done:
                continue
            rng = random.Random(f"{config.seed}/{case}")
            query = deciding_query(task, instruction.text, rng)
            record = _one_case(scorer, predictor, backend, query, task, intent, rng)
            record |= {"case": case, "instruction": instruction.text}
            append_record(path, record)
            done[case] = record
    cases = list(done.values())
    summary = summarise(cases)
    run.file("results.json").write_text(
        json.dumps({"config": asdict(config), "qhat": predictor.qhat, **summary}, indent=2) + "\n"
    )
    return summary


def _one_case(
    scorer: ScoreFunction,
    predictor: SequenceConformalPredictor,
    backend: Backend,
    query: Query,
    task: Task,
    intent: str,
    rng: random.Random,
) -> dict[str, Any]:
    record: dict[str, Any] = {"intent": intent}
    try:
        first = predictor.predict_set(scorer.score(query).probs)
    except VerifyError as error:
        return record | {"error": str(error), "asked": False}
    record["first_set"] = sorted(first.members)
    decision = Decision.from_set(first)
    record["asked"] = decision.kind is DecisionKind.CLARIFY
    if not record["asked"]:
        return record
    user = SimulatedUser(task.outcomes, intent, np.random.default_rng(rng.randrange(2**32)))
    try:
        clarification = clarify_free_text(backend, query, first, user)
        assert clarification.instruction is not None
        second = predictor.predict_set(
            scorer.score(query.with_instruction(clarification.instruction)).probs
        )
    except VerifyError as error:
        return record | {"error": str(error)}
    return record | {
        "question": clarification.question,
        "answer": clarification.answer,
        "rewritten": clarification.instruction,
        "names_alternatives": _names_both(clarification.question, task),
        "second_set": sorted(second.members),
        "resolved": _resolves(query, second, task, intent),
    }


def _resolves(query: Query, prediction: PredictionSet, task: Task, intent: str) -> bool:
    """A singleton whose outcome achieves the user's intent."""
    if prediction.size != 1 or prediction.contains_none:
        return False
    (option,) = prediction.members
    key = query.options[option].outcome
    return key is not None and task.outcomes.achieves(key, intent)


def summarise(cases: Sequence[dict[str, Any]]) -> dict[str, Any]:
    asked = [c for c in cases if c.get("asked")]
    answered = [c for c in asked if "resolved" in c]

    def share(items: Sequence[dict[str, Any]], key: str) -> float:
        return sum(bool(c.get(key)) for c in items) / len(items) if items else float("nan")

    return {
        "cases": len(cases),
        "asked": share(cases, "asked"),
        "verifier_errors": sum("error" in c for c in cases),
        "names_alternatives": share(answered, "names_alternatives"),
        "resolved_to_the_users_intent": share(answered, "resolved"),
        "resolved_among_all_cases": share(cases, "resolved"),
    }
