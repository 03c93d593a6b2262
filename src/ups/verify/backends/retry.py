"""Retries with exponential backoff for the remote backends (OpenAI-compatible, Gemini).

Both SDKs can retry on their own, but with different defaults; the backends switch those off and
use this one policy, so that a 429 from either provider is handled the same way and the waits
are visible in one place. Delays are deterministic (no jitter): a server's ``Retry-After`` is
honoured when it asks for longer than the backoff.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from ups.verify.errors import BackendError

T = TypeVar("T")
logger = logging.getLogger(__name__)

RETRYABLE_STATUS = frozenset({408, 409, 429, 500, 502, 503, 504, 529})
"""HTTP statuses worth retrying: timeouts, rate limits, overload and server errors."""


@dataclass(frozen=True)
class Transient:
    """A failure classified as worth retrying, with the server's requested wait if any."""

    reason: str
    retry_after: float | None = None


@dataclass(frozen=True)
class RetryPolicy:
    """At most ``max_attempts`` calls; waits ``initial_delay * multiplier**k``, capped."""

    max_attempts: int = 5
    initial_delay: float = 1.0
    multiplier: float = 2.0
    max_delay: float = 30.0

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")
        if self.initial_delay < 0 or self.max_delay < 0 or self.multiplier < 1:
            raise ValueError("delays must be >= 0 and the multiplier >= 1")

    def delay(self, retry: int, retry_after: float | None = None) -> float:
        """Seconds to wait before retry number ``retry`` (1-based)."""
        backoff = self.initial_delay * self.multiplier ** (retry - 1)
        if retry_after is not None:
            backoff = max(backoff, retry_after)
        return min(backoff, self.max_delay)

    def run(
        self,
        call: Callable[[], T],
        classify: Callable[[Exception], Transient | None],
        *,
        what: str,
        sleep: Callable[[float], None] = time.sleep,
    ) -> T:
        """Run ``call``; retry while ``classify`` calls its failure transient.

        A failure ``classify`` does not recognise propagates at once (a bad request will not
        get better by asking again); a transient one that persists becomes a
        :class:`BackendError` naming ``what`` and the last reason.
        """
        for attempt in range(1, self.max_attempts + 1):
            try:
                return call()
            except Exception as error:
                transient = classify(error)
                if transient is None:
                    raise
                if attempt == self.max_attempts:
                    raise BackendError(
                        f"{what} failed after {attempt} attempt(s): {transient.reason}. Check "
                        "that the server is reachable and within its rate limits, then retry."
                    ) from error
                wait = self.delay(attempt, transient.retry_after)
                logger.warning(
                    "%s: %s; retry %d/%d in %.1f s",
                    what,
                    transient.reason,
                    attempt,
                    self.max_attempts - 1,
                    wait,
                )
                sleep(wait)
        raise AssertionError("unreachable: the loop returns or raises")


def parse_retry_after(value: str | None) -> float | None:
    """Seconds from a ``Retry-After`` header given as a number (HTTP dates are ignored)."""
    if value is None:
        return None
    try:
        seconds = float(value)
    except ValueError:
        return None
    return seconds if seconds >= 0 else None
