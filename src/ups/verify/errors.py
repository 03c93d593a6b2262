"""Errors of the verifier, each saying what went wrong and what to do about it."""

from __future__ import annotations


class VerifyError(RuntimeError):
    """Base class of every error raised by :mod:`ups.verify`."""


class NotSupportedError(VerifyError):
    """The backend cannot do what was asked (e.g. it exposes no logits or logprobs)."""


NotSupported = NotSupportedError
"""Short alias: ``except NotSupported`` reads as the issue and the docs name it."""


class BackendError(VerifyError):
    """A backend call failed for good (after the retries its policy allows)."""


class CacheMissError(VerifyError):
    """A read-only response cache has no reply for a request."""


class NoChoiceProbabilityError(VerifyError):
    """None of the candidates (e.g. the option letters) has any probability among the tokens a
    backend reported, so there is no distribution to score with."""


class ReplyParseError(ValueError):
    """A reply does not carry what the prompt asked for; ``reason`` says why, for the model."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class VerifierReplyError(VerifyError):
    """A model kept answering a prompt role unusably, corrective follow-ups included.

    Carries the role, the model and the last reply, so a failed run shows exactly which prompt
    broke on which model and how, instead of a number that was silently made up.
    """

    def __init__(self, role: str, model: str, reply: str, reason: str, attempts: int) -> None:
        excerpt = reply if len(reply) <= 400 else reply[:400] + "..."
        super().__init__(
            f"{model} gave no usable reply to the '{role}' prompt after {attempts} attempt(s): "
            f"{reason}. Last reply: {excerpt!r}. Use a more capable model (--llm), or raise "
            "the number of corrective follow-ups."
        )
        self.role = role
        self.model = model
        self.reply = reply
        self.reason = reason
        self.attempts = attempts
