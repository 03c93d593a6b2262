"""How the steering loop asks the user when the prediction set holds several options.

Free text (the paper's Section IV-C) needs a language model to write the question and rewrite
the instruction from the answer; the structured question (KnowNo's multiple choice) needs none.
A free-text round the model cannot produce falls back to the structured question, and says so in
the result, rather than leaving the robot without a way forward.
"""

from __future__ import annotations

import logging
from typing import Protocol

from ups.types import PredictionSet, Query
from ups.users import User
from ups.verify.backends.base import Backend
from ups.verify.clarify import Clarification, clarify_free_text, clarify_structured
from ups.verify.errors import VerifyError

log = logging.getLogger(__name__)


class Clarifier(Protocol):
    def clarify(self, query: Query, prediction: PredictionSet, user: User) -> Clarification: ...


class StructuredClarifier:
    """Lists the real options of the set; the user picks one or "none of these"."""

    def clarify(self, query: Query, prediction: PredictionSet, user: User) -> Clarification:
        return clarify_structured(query, prediction, user)


class FreeTextClarifier:
    """A language-model question, the user's own words, and a rewritten instruction."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend

    def clarify(self, query: Query, prediction: PredictionSet, user: User) -> Clarification:
        try:
            return clarify_free_text(self.backend, query, prediction, user)
        except VerifyError as error:
            log.warning("free-text clarification failed (%s); asking a structured question", error)
            return clarify_structured(query, prediction, user)
