"""Language-model backends behind one protocol, opened from a spec string.

See :mod:`ups.verify.backends.base` for the protocol and :mod:`ups.verify.backends.spec` for the
spec syntax. The SDK-backed modules are imported lazily, so that opening ``local:smollm2`` does
not import the OpenAI and Gemini SDKs and vice versa.
"""

from ups.verify.backends.base import (
    Backend,
    ChoiceDistribution,
    Completion,
    Message,
    Prompt,
)
from ups.verify.backends.retry import RetryPolicy
from ups.verify.backends.spec import BackendSpec, open_backend, parse_spec
from ups.verify.errors import BackendError, NotSupported, NotSupportedError

__all__ = [
    "Backend",
    "BackendError",
    "BackendSpec",
    "ChoiceDistribution",
    "Completion",
    "Message",
    "NotSupported",
    "NotSupportedError",
    "Prompt",
    "RetryPolicy",
    "open_backend",
    "parse_spec",
]
