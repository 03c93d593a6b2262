"""Keeping the evaluation out of the training data.

The paper's instruction tables are what the adapted verifier is evaluated on, so no generated
instruction may equal one of them after normalisation (case, punctuation, whitespace) or be a
near-duplicate: its token-set Jaccard similarity to every evaluation instruction must stay at
or below a limit (0.8). The generator drops whatever fails, and reports how close it came.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field

JACCARD_LIMIT = 0.8
_WORD = re.compile(r"[a-z0-9']+")


def normalise(text: str) -> str:
    """Lower case, every run of punctuation or whitespace removed."""
    return re.sub(r"[\W_]+", "", text.lower())


def token_set(text: str) -> frozenset[str]:
    return frozenset(_WORD.findall(text.lower()))


def jaccard(a: frozenset[str], b: frozenset[str]) -> float:
    union = a | b
    return len(a & b) / len(union) if union else 1.0


@dataclass
class EvaluationGuard:
    """Accepts an instruction only if it is neither equal nor too similar to any held-out one."""

    held_out: Iterable[str]
    limit: float = JACCARD_LIMIT
    rejected: int = 0
    closest: float = 0.0
    """The highest similarity of an accepted instruction to any held-out one."""
    _normalised: set[str] = field(init=False, repr=False)
    _tokens: list[frozenset[str]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        texts = list(self.held_out)
        if not texts:
            raise ValueError("the guard needs the held-out instructions it protects")
        self._normalised = {normalise(t) for t in texts}
        self._tokens = [token_set(t) for t in texts]

    def similarity(self, text: str) -> float:
        tokens = token_set(text)
        return max(jaccard(tokens, other) for other in self._tokens)

    def accept(self, text: str) -> bool:
        similarity = self.similarity(text)
        if normalise(text) in self._normalised or similarity > self.limit:
            self.rejected += 1
            return False
        self.closest = max(self.closest, similarity)
        return True
