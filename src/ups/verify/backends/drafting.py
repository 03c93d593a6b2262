"""Drafts for greedy decoding, looked up in text the reply is likely to repeat.

A decode step of a small model on one core is bound by reading every weight once (40-60 ms for
SmolLM2-135M in float32), and appending a few tokens in one pass costs little more than one
step. The verifier's replies copy a great deal: a list of intents repeats its first line with
one word changed, a rewritten instruction repeats the instruction, and a reply branch repeats
the greedy reply it deviates from. So the decoder guesses the next tokens by finding the latest
tokens of the sequence earlier in a source (the sequence itself, or another reply) and copying
what followed there ("prompt lookup" drafting), and checks the whole guess in one pass: each
drafted token is kept only while it is the model's own greedy choice, so the reply is the
greedy reply whatever the draft (up to the float rounding of a pass over several positions).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class DraftSettings:
    """How drafts are looked up. The defaults were chosen on replies to generated dev
    instructions (``benchmarks/bench_drafting.py``, seed 777), not on the latency benchmark's
    query."""

    longest_match: int = 3
    """The longest ending of the sequence that is looked up (the longest match wins)."""
    shortest_match: int = 2
    """Endings shorter than this are too common to predict what follows."""
    max_tokens: int = 12
    """Tokens copied per draft. Checking a few tokens costs about two steps whether they are 2
    or 16 (the matrix products stay bound by reading the weights), so a long guess costs
    little more than a short one when it fails early."""

    def __post_init__(self) -> None:
        if not 1 <= self.shortest_match <= self.longest_match:
            raise ValueError(
                "draft matches need 1 <= shortest_match <= longest_match, got "
                f"{self.shortest_match} and {self.longest_match}"
            )
        if self.max_tokens < 1:
            raise ValueError(f"a draft holds at least one token, got max_tokens={self.max_tokens}")


def draft_continuation(
    sequence: Sequence[int],
    sources: Sequence[Sequence[int]] = (),
    *,
    limit: int,
    settings: DraftSettings = DraftSettings(),
) -> list[int]:
    """Up to ``min(limit, settings.max_tokens)`` tokens that may follow ``sequence``: what
    followed the latest occurrence of its longest looked-up ending, searched first in each of
    ``sources`` in order and then earlier in ``sequence`` itself; empty when nothing matches."""
    count = min(limit, settings.max_tokens)
    if count <= 0:
        return []
    for length in range(
        min(settings.longest_match, len(sequence)), settings.shortest_match - 1, -1
    ):
        ending = list(sequence[-length:])
        for source in (*sources, sequence):
            follow = _latest_follow(source, ending)
            if follow is not None:
                return list(source[follow : follow + count])
    return []


def _latest_follow(source: Sequence[int], ending: list[int]) -> int | None:
    """The index after the latest occurrence of ``ending`` in ``source`` that some token
    follows (in the sequence itself, never its own ending), or None."""
    length = len(ending)
    for end in range(len(source) - 1, length - 1, -1):
        if list(source[end - length : end]) == ending:
            return end
    return None
