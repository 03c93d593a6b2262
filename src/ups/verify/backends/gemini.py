"""Google's Gemini models through the official ``google-genai`` SDK (the paper's verifier).

The SDK's own retries stay off (its default) and the shared
:class:`~ups.verify.backends.retry.RetryPolicy` retries 429 and 5xx. The key comes from
``GEMINI_API_KEY`` (or ``GOOGLE_API_KEY``). System messages become the system instruction and
assistant turns the ``model`` role.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import httpx2
from google import genai
from google.genai import errors as genai_errors
from google.genai import types as genai_types

from ups.verify.backends.base import (
    MAX_TOP_LOGPROBS,
    ChoiceDistribution,
    Completion,
    GeneratedToken,
    Prompt,
    check_candidates,
    check_sampling,
    combine_token_logprobs,
)
from ups.verify.backends.retry import RETRYABLE_STATUS, RetryPolicy, Transient, parse_retry_after
from ups.verify.errors import BackendError, NotSupportedError

KEY_ENVS = ("GEMINI_API_KEY", "GOOGLE_API_KEY")
API_VERSION = "v1beta"


def _classify(error: Exception) -> Transient | None:
    if isinstance(error, genai_errors.APIError):
        if error.code not in RETRYABLE_STATUS:
            return None
        headers = getattr(error.response, "headers", None)
        retry_after = parse_retry_after(headers.get("retry-after") if headers else None)
        return Transient(f"HTTP {error.code}: {error.message}", retry_after)
    if isinstance(error, httpx2.TransportError):
        return Transient(f"connection failed ({error})")
    return None


def api_key_from_env() -> str | None:
    for name in KEY_ENVS:
        value = os.environ.get(name)
        if value:
            return value
    return None


class GeminiBackend:
    """A Gemini model. ``base_url`` points the SDK at another endpoint (a proxy, a replay)."""

    def __init__(
        self,
        model: str,
        *,
        api_key: str | None = None,
        base_url: str | None = None,
        timeout: float = 120.0,
        retry: RetryPolicy | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not model:
            raise ValueError("a Gemini backend needs a model name, e.g. gemini-2.0-flash")
        key = api_key or api_key_from_env()
        if not key:
            raise BackendError(
                f"no Gemini API key: set one of the environment variables {', '.join(KEY_ENVS)}"
            )
        self._model = model
        self._retry = retry or RetryPolicy()
        self._sleep = sleep
        # The API version is pinned so that a replay server sees the same paths as the real API.
        http = genai_types.HttpOptions(
            base_url=base_url, api_version=API_VERSION, timeout=int(timeout * 1000)
        )
        self._client = genai.Client(api_key=key, http_options=http)

    @property
    def name(self) -> str:
        return f"gemini:{self._model}"

    @property
    def model(self) -> str:
        return self._model

    def _generate(self, prompt: Prompt, config: dict[str, Any]) -> Any:
        contents: Any
        if isinstance(prompt, str):
            contents = prompt
        else:
            system = "\n\n".join(m.content for m in prompt if m.role == "system")
            if system:
                config["system_instruction"] = system
            contents = [
                genai_types.Content(
                    role="model" if m.role == "assistant" else "user",
                    parts=[genai_types.Part(text=m.content)],
                )
                for m in prompt
                if m.role != "system"
            ]
            if not contents:
                raise ValueError("a chat prompt needs at least one user message")
        settings = genai_types.GenerateContentConfig(candidate_count=1, **config)

        def call() -> Any:
            return self._client.models.generate_content(
                model=self._model, contents=contents, config=settings
            )

        try:
            return self._retry.run(call, _classify, what=self.name, sleep=self._sleep)
        except genai_errors.APIError as error:
            raise BackendError(
                f"{self.name} rejected the request: HTTP {error.code}: {error.message}"
            ) from error

    @staticmethod
    def _usage(response: Any) -> tuple[int, int]:
        usage = response.usage_metadata
        if usage is None:
            return 0, 0
        return usage.prompt_token_count or 0, usage.candidates_token_count or 0

    def complete(
        self,
        prompt: Prompt,
        *,
        temperature: float = 0.0,
        max_tokens: int = 256,
        stop: Sequence[str] = (),
        seed: int | None = None,
        top_logprobs: int = 0,
    ) -> Completion:
        stops = check_sampling(temperature, max_tokens, stop, top_logprobs)
        config: dict[str, Any] = {"temperature": temperature, "max_output_tokens": max_tokens}
        if stops:
            config["stop_sequences"] = list(stops)
        if seed is not None:
            config["seed"] = seed
        if top_logprobs:
            config.update(response_logprobs=True, logprobs=top_logprobs)
        response = self._generate(prompt, config)
        prompt_tokens, completion_tokens = self._usage(response)
        candidates = response.candidates or []
        finish = candidates[0].finish_reason if candidates else None
        result = candidates[0].logprobs_result if candidates and top_logprobs else None
        return Completion(
            text=response.text or "",
            prompt_tokens=prompt_tokens,
            completion_tokens=completion_tokens,
            finish_reason=None if finish is None else str(getattr(finish, "value", finish)),
            tokens=_tokens(result),
        )

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        names = check_candidates(candidates)
        config: dict[str, Any] = {
            "temperature": 0.0,
            "max_output_tokens": 1,
            "response_logprobs": True,
            "logprobs": MAX_TOP_LOGPROBS,
        }
        response = self._generate(prompt, config)
        candidates_ = response.candidates or []
        result = candidates_[0].logprobs_result if candidates_ else None
        tops = result.top_candidates if result else None
        if not tops or not tops[0].candidates:
            raise NotSupportedError(
                f"{self.name} returned no logprobs for this request; use a model that exposes "
                "them (e.g. gemini-2.0-flash) or a score function that needs none"
            )
        first = [
            (c.token or "", c.log_probability)
            for c in tops[0].candidates
            if c.log_probability is not None
        ]
        prompt_tokens, completion_tokens = self._usage(response)
        return ChoiceDistribution(
            names,
            combine_token_logprobs(names, first),
            prompt_tokens=prompt_tokens,
            completion_tokens=completion_tokens,
        )


def _tokens(result: Any) -> tuple[GeneratedToken, ...]:
    """Gemini's ``logprobs_result`` (chosen candidates and, per step, the top candidates) as
    tokens; empty when the response carries none."""
    chosen = (result.chosen_candidates if result else None) or []
    tops = (result.top_candidates if result else None) or []
    tokens = []
    for i, candidate in enumerate(chosen):
        step = tops[i].candidates if i < len(tops) and tops[i].candidates else []
        top = tuple(
            (c.token or "", float(c.log_probability)) for c in step if c.log_probability is not None
        )
        logprob = candidate.log_probability
        tokens.append(
            GeneratedToken(candidate.token or "", -math.inf if logprob is None else logprob, top)
        )
    return tuple(tokens)
