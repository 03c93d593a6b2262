"""Clarification: turning a prediction set with several options into a question for the user.

Two modes:

- free text (needs a language model): the model writes a question about the options in the
  set; the user answers in their own words; the model rewrites the instruction to include what
  the answer settles, and the verifier runs again on the rewritten instruction (paper, IV-C);
- structured (no language model, as KnowNo does): the user is shown the options in the set and
  picks one, or "none of these", which then calls for an intervention.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ups.types import Option, PredictionSet, Query
from ups.users import User
from ups.verify.backends.base import Backend
from ups.verify.conversation import Usage, ask
from ups.verify.parsing import parse_text
from ups.verify.prompts import PromptRole, lettered, render

STRUCTURED_PROMPT = "Which of these outcomes do you want?"
_MAX_QUESTION_CHARS = 400
_MAX_INSTRUCTION_CHARS = 400


@dataclass(frozen=True)
class StructuredQuestion:
    """The real options of a prediction set, shown for the user to pick from.

    "None of these" is not among ``choices`` (a user interface offers it separately).
    """

    prompt: str
    choices: tuple[Option, ...]


@dataclass(frozen=True)
class Clarification:
    """What one round of clarification produced.

    Free-text mode fills ``answer`` and ``instruction`` (the rewritten one). Structured mode
    fills ``choice`` (a query option index), or leaves it ``None`` when the user picked
    "none of these".
    """

    question: str
    structured: bool
    answer: str | None = None
    instruction: str | None = None
    choice: int | None = None
    usage: Usage = field(default_factory=Usage)

    @property
    def none_chosen(self) -> bool:
        return self.structured and self.choice is None


def _real_members(query: Query, prediction: PredictionSet) -> tuple[int, ...]:
    if prediction.n_options != query.n_options:
        raise ValueError(
            f"prediction set over {prediction.n_options} options for a query with {query.n_options}"
        )
    members = tuple(sorted(m for m in prediction.members if m != query.none_index))
    if not members:
        raise ValueError(
            "the prediction set holds no real option: there is nothing to ask about (the "
            "robot should ask for an intervention instead)"
        )
    return members


def structured_question(query: Query, prediction: PredictionSet) -> StructuredQuestion:
    members = _real_members(query, prediction)
    return StructuredQuestion(STRUCTURED_PROMPT, tuple(query.options[m] for m in members))


def generate_question(
    backend: Backend,
    query: Query,
    prediction: PredictionSet,
    *,
    usage: Usage,
    max_corrections: int = 2,
) -> str:
    """A question that lets the user say which of the set's outcomes they want."""
    members = _real_members(query, prediction)
    prompt = render(
        PromptRole.CLARIFY_QUESTION,
        instruction=query.instruction,
        options=lettered([query.options[m].text for m in members]),
    )
    return ask(
        backend,
        prompt,
        lambda reply: parse_text(reply, max_chars=_MAX_QUESTION_CHARS),
        usage=usage,
        max_tokens=80,
        max_corrections=max_corrections,
    ).value


def rewrite_instruction(
    backend: Backend,
    instruction: str,
    question: str,
    answer: str,
    *,
    usage: Usage,
    max_corrections: int = 2,
) -> str:
    """The instruction rewritten to include what the user's answer settles."""
    if not answer.strip():
        raise ValueError("the user's answer is empty: ask again rather than rewrite")
    prompt = render(
        PromptRole.REWRITE_INSTRUCTION, instruction=instruction, question=question, answer=answer
    )
    return ask(
        backend,
        prompt,
        lambda reply: parse_text(reply, max_chars=_MAX_INSTRUCTION_CHARS),
        usage=usage,
        max_tokens=80,
        max_corrections=max_corrections,
    ).value


def clarify_structured(query: Query, prediction: PredictionSet, user: User) -> Clarification:
    """One structured round: the user picks one of the set's options or "none of these"."""
    question = structured_question(query, prediction)
    picked = user.choose(question.prompt, question.choices)
    if picked is not None and not 0 <= picked < len(question.choices):
        raise ValueError(
            f"the user picked choice {picked}, but there are {len(question.choices)} choices"
        )
    return Clarification(
        question=question.prompt,
        structured=True,
        choice=None if picked is None else question.choices[picked].index,
    )


def clarify_free_text(
    backend: Backend,
    query: Query,
    prediction: PredictionSet,
    user: User,
    *,
    max_corrections: int = 2,
) -> Clarification:
    """One free-text round: question, the user's answer, the rewritten instruction."""
    usage = Usage()
    question = generate_question(
        backend, query, prediction, usage=usage, max_corrections=max_corrections
    )
    answer = user.answer(question)
    instruction = rewrite_instruction(
        backend, query.instruction, question, answer, usage=usage, max_corrections=max_corrections
    )
    return Clarification(
        question=question, structured=False, answer=answer, instruction=instruction, usage=usage
    )
