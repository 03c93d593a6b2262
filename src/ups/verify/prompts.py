"""The verifier's prompts: one template file per role, shipped as package data.

A template file (``templates/<role>.txt``) has sections introduced by a line ``[system]``,
``[user]`` or ``[format]``. ``system`` and ``user`` become the chat messages; ``format`` is a
short reminder of the expected reply, sent with a corrective follow-up when a reply could not be
parsed. Placeholders are ``$name`` (:class:`string.Template`), and rendering fails on any
missing one, so a prompt is never sent with a hole in it. Keeping the text out of the code lets
a user adapt the prompts to their model without touching the logic.
"""

from __future__ import annotations

import re
import string
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from functools import cache
from importlib import resources

from ups.types import Query, option_letter
from ups.verify.backends.base import Message

_SECTION = re.compile(r"^\[(system|user|format)\]\s*$", re.MULTILINE)


class PromptRole(StrEnum):
    """Every job the language model does, one template each."""

    NARRATE_GRASP = "narrate_grasp"
    NARRATE_PLACE = "narrate_place"
    FOREWARN_SELECT = "forewarn_select"
    VANILLA_SCORE = "vanilla_score"
    COT_ANALYSE = "cot_analyse"
    COT_SCORE = "cot_score"
    INTENT_HYPOTHESES = "intent_hypotheses"
    INTENT_PROBABILITIES = "intent_probabilities"
    INTENT_OPTION_SCORE = "intent_option_score"
    CLARIFY_QUESTION = "clarify_question"
    REWRITE_INSTRUCTION = "rewrite_instruction"
    CORRECTION = "correction"


@dataclass(frozen=True)
class PromptTemplate:
    role: PromptRole
    system: string.Template | None
    user: string.Template
    format: string.Template | None


@dataclass(frozen=True)
class RenderedPrompt:
    """The messages of one request, and the format reminder for corrective follow-ups."""

    role: PromptRole
    messages: tuple[Message, ...]
    format_reminder: str | None


def parse_template(role: PromptRole, text: str) -> PromptTemplate:
    """Split a template file into its sections (exposed so users can check their own files)."""
    parts = _SECTION.split(text)
    if parts[0].strip():
        raise ValueError(f"template '{role}' has text before its first [section] line")
    sections: dict[str, str] = {}
    for name, body in zip(parts[1::2], parts[2::2], strict=True):
        if name in sections:
            raise ValueError(f"template '{role}' has two [{name}] sections")
        sections[name] = body.strip("\n")
    if "user" not in sections or not sections["user"].strip():
        raise ValueError(f"template '{role}' has no [user] section")

    def template(name: str) -> string.Template | None:
        return string.Template(sections[name]) if name in sections else None

    user = string.Template(sections["user"])
    return PromptTemplate(role, template("system"), user, template("format"))


@cache
def load_template(role: PromptRole) -> PromptTemplate:
    text = (
        resources.files("ups.verify")
        .joinpath("templates", f"{role.value}.txt")
        .read_text(encoding="utf-8")
    )
    return parse_template(role, text)


def _substitute(role: PromptRole, template: string.Template, values: Mapping[str, str]) -> str:
    try:
        return template.substitute(values)
    except KeyError as error:
        raise ValueError(f"prompt '{role}' needs the value ${error.args[0]}") from None


def render(role: PromptRole, **values: str) -> RenderedPrompt:
    template = load_template(role)
    messages = []
    if template.system is not None:
        messages.append(Message("system", _substitute(role, template.system, values)))
    messages.append(Message("user", _substitute(role, template.user, values)))
    reminder = None if template.format is None else _substitute(role, template.format, values)
    return RenderedPrompt(role, tuple(messages), reminder)


def correction(reason: str, format_reminder: str | None) -> Message:
    """The corrective follow-up sent after an unusable reply."""
    template = load_template(PromptRole.CORRECTION)
    values = {"reason": reason.rstrip("."), "format": format_reminder or ""}
    return Message("user", _substitute(PromptRole.CORRECTION, template.user, values).rstrip())


# --- pieces shared by several prompts ------------------------------------------------------


def letters(n: int) -> tuple[str, ...]:
    return tuple(option_letter(i) for i in range(n))


def lettered(items: Sequence[str]) -> str:
    """``A) first``, ``B) second``, ... one per line."""
    return "\n".join(f"{option_letter(i)}) {text}" for i, text in enumerate(items))


def letter_list(labels: Sequence[str]) -> str:
    """``A, B or C``."""
    if len(labels) == 1:
        return labels[0]
    return ", ".join(labels[:-1]) + " or " + labels[-1]


def probability_format(labels: Sequence[str]) -> str:
    return "\n".join(f"{label}: <probability>" for label in labels)


def option_values(query: Query) -> dict[str, str]:
    """Template values describing a query's options (``$options``, ``$letters``, ``$format``)."""
    labels = letters(query.n_options)
    return {
        "instruction": query.instruction,
        "options": lettered([option.text for option in query.options]),
        "letters": letter_list(labels),
        "format": probability_format(labels),
    }


def narration_prompt(phase: str, task: str, sentences: Sequence[str]) -> RenderedPrompt:
    """The narrator's prompt for one phase; the reply must be one of ``sentences``.

    Giving the narrator the task's outcome sentences keeps narrations of the same outcome
    identical, which is what lets the pipeline group them into one option. ``grasp`` uses the
    grasping template; every later phase (place, insert, carry) the placing one.
    """
    if not sentences:
        raise ValueError("a narration prompt needs the outcome sentences to choose from")
    role = PromptRole.NARRATE_GRASP if phase == "grasp" else PromptRole.NARRATE_PLACE
    listed = "\n".join(f"- {s}" for s in sentences)
    return render(role, task=task, sentences=listed)
