"""The shared retry policy: backoff, Retry-After, giving up, and not retrying lost causes."""

from __future__ import annotations

import pytest

from ups.verify.backends.retry import RetryPolicy, Transient, parse_retry_after
from ups.verify.errors import BackendError


class FakeFlaky:
    def __init__(self, failures: list[Exception]) -> None:
        self.failures = failures
        self.calls = 0

    def __call__(self) -> str:
        self.calls += 1
        if self.failures:
            raise self.failures.pop(0)
        return "ok"


class BusyError(Exception):
    def __init__(self, retry_after: float | None = None) -> None:
        self.retry_after = retry_after


def classify(error: Exception) -> Transient | None:
    if isinstance(error, BusyError):
        return Transient("busy", error.retry_after)
    return None


def test_backoff_delays() -> None:
    policy = RetryPolicy(initial_delay=1.0, multiplier=2.0, max_delay=5.0)
    assert [policy.delay(k) for k in (1, 2, 3, 4)] == [1.0, 2.0, 4.0, 5.0]
    assert policy.delay(1, retry_after=3.0) == 3.0
    assert policy.delay(1, retry_after=60.0) == 5.0
    assert policy.delay(3, retry_after=0.5) == 4.0


def test_retries_transient_failures_then_succeeds() -> None:
    waits: list[float] = []
    call = FakeFlaky([BusyError(), BusyError(retry_after=7.0)])
    policy = RetryPolicy(max_attempts=5, initial_delay=0.5, max_delay=10.0)
    assert policy.run(call, classify, what="test", sleep=waits.append) == "ok"
    assert call.calls == 3
    assert waits == [0.5, 7.0]


def test_gives_up_with_a_backend_error() -> None:
    waits: list[float] = []
    call = FakeFlaky([BusyError()] * 10)
    with pytest.raises(BackendError, match="test failed after 3 attempt"):
        RetryPolicy(max_attempts=3).run(call, classify, what="test", sleep=waits.append)
    assert call.calls == 3 and len(waits) == 2


def test_permanent_failures_are_not_retried() -> None:
    call = FakeFlaky([KeyError("bad request")])
    with pytest.raises(KeyError):
        RetryPolicy().run(call, classify, what="test", sleep=lambda _: None)
    assert call.calls == 1


def test_retry_after_header_values() -> None:
    assert parse_retry_after("2.5") == 2.5
    assert parse_retry_after(None) is None
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT") is None
    assert parse_retry_after("-1") is None


def test_policy_validation() -> None:
    with pytest.raises(ValueError):
        RetryPolicy(max_attempts=0)
    with pytest.raises(ValueError):
        RetryPolicy(multiplier=0.5)
