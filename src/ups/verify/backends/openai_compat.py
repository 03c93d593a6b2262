"""Any OpenAI-compatible server (OpenAI, vLLM, llama.cpp server, Ollama, ``ups serve-llm``).

Goes through the official ``openai`` SDK with the SDK's own retries switched off, so that the
shared :class:`~ups.verify.backends.retry.RetryPolicy` decides (429 and 5xx are retried with
backoff, honouring ``Retry-After``). Chat prompts use ``/chat/completions``; plain-text prompts
use the legacy ``/completions`` endpoint, which most self-hosted servers provide.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any, cast
from urllib.parse import urlparse

import openai
from openai.types.chat import ChatCompletionMessageParam

from ups.verify.backends.base import (
    MAX_TOP_LOGPROBS,
    ChoiceDistribution,
    Completion,
    GeneratedToken,
    Message,
    Prompt,
    check_candidates,
    check_sampling,
    combine_token_logprobs,
)
from ups.verify.backends.retry import RETRYABLE_STATUS, RetryPolicy, Transient, parse_retry_after
from ups.verify.errors import BackendError, NotSupportedError

DEFAULT_KEY_ENV = "OPENAI_API_KEY"
_LOOPBACK = frozenset({"localhost", "127.0.0.1", "::1"})


def _classify(error: Exception) -> Transient | None:
    if isinstance(error, openai.APITimeoutError):
        return Transient("request timed out")
    if isinstance(error, openai.APIConnectionError):
        return Transient(f"connection failed ({error})")
    if isinstance(error, openai.APIStatusError) and error.status_code in RETRYABLE_STATUS:
        retry_after = parse_retry_after(error.response.headers.get("retry-after"))
        return Transient(f"HTTP {error.status_code}: {error.message}", retry_after)
    return None


def _chat_messages(prompt: Sequence[Message]) -> list[ChatCompletionMessageParam]:
    return [cast("ChatCompletionMessageParam", m.to_dict()) for m in prompt]


class OpenAIBackend:
    """A model on an OpenAI-compatible server; the key comes from ``api_key_env``.

    Servers on the loopback interface usually need no key, so one is only required for other
    hosts.
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        api_key: str | None = None,
        api_key_env: str = DEFAULT_KEY_ENV,
        timeout: float = 120.0,
        retry: RetryPolicy | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not model:
            raise ValueError("an OpenAI-compatible backend needs a model name")
        parsed = urlparse(base_url)
        if parsed.scheme not in ("http", "https") or not parsed.hostname:
            raise ValueError(
                f"base URL {base_url!r} is not an http(s) URL, e.g. http://127.0.0.1:8000/v1"
            )
        key = api_key or os.environ.get(api_key_env)
        if not key:
            if parsed.hostname not in _LOOPBACK:
                raise BackendError(
                    f"no API key for {base_url}: set the {api_key_env} environment variable"
                )
            key = "not-needed-on-loopback"
        self._base_url = base_url.rstrip("/")
        self._model = model
        self._retry = retry or RetryPolicy()
        self._sleep = sleep
        self._client = openai.OpenAI(
            base_url=self._base_url, api_key=key, timeout=timeout, max_retries=0
        )

    @property
    def name(self) -> str:
        return f"openai:{self._base_url}#{self._model}"

    @property
    def model(self) -> str:
        return self._model

    def _call(self, request: Callable[[], Any]) -> Any:
        try:
            return self._retry.run(request, _classify, what=self.name, sleep=self._sleep)
        except openai.APIStatusError as error:
            raise BackendError(
                f"{self.name} rejected the request: HTTP {error.status_code}: {error.message}"
            ) from error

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
        options: dict[str, Any] = {
            "model": self._model,
            "temperature": temperature,
            "max_tokens": max_tokens,
        }
        if stops:
            options["stop"] = list(stops)
        if seed is not None:
            options["seed"] = seed
        tokens: tuple[GeneratedToken, ...] = ()
        try:
            if isinstance(prompt, str):
                if top_logprobs:
                    options["logprobs"] = top_logprobs
                response = self._call(
                    lambda: self._client.completions.create(prompt=prompt, **options)
                )
                choice = response.choices[0]
                text = choice.text
                if top_logprobs:
                    tokens = _completion_tokens(choice.logprobs)
            else:
                if top_logprobs:
                    options.update(logprobs=True, top_logprobs=top_logprobs)
                messages = _chat_messages(prompt)
                response = self._call(
                    lambda: self._client.chat.completions.create(messages=messages, **options)
                )
                choice = response.choices[0]
                text = choice.message.content or ""
                if top_logprobs:
                    tokens = _chat_tokens(choice.logprobs)
        except BackendError as error:
            if top_logprobs and isinstance(error.__cause__, openai.BadRequestError):
                raise NotSupportedError(
                    f"{self.name} rejected a logprobs request ({error.__cause__.message})"
                ) from error
            raise
        usage = response.usage
        return Completion(
            text=text,
            prompt_tokens=usage.prompt_tokens if usage else 0,
            completion_tokens=usage.completion_tokens if usage else 0,
            finish_reason=choice.finish_reason,
            tokens=tokens,
        )

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        names = check_candidates(candidates)
        options: dict[str, Any] = {"model": self._model, "temperature": 0.0, "max_tokens": 1}
        try:
            if isinstance(prompt, str):
                response = self._call(
                    lambda: self._client.completions.create(
                        prompt=prompt, logprobs=MAX_TOP_LOGPROBS, **options
                    )
                )
                logprobs = response.choices[0].logprobs
                tops = logprobs.top_logprobs if logprobs else None
                first = list(tops[0].items()) if tops else None
            else:
                messages = _chat_messages(prompt)
                response = self._call(
                    lambda: self._client.chat.completions.create(
                        messages=messages,
                        logprobs=True,
                        top_logprobs=MAX_TOP_LOGPROBS,
                        **options,
                    )
                )
                logprobs = response.choices[0].logprobs
                content = logprobs.content if logprobs else None
                first = [(t.token, t.logprob) for t in content[0].top_logprobs] if content else None
        except BackendError as error:
            if isinstance(error.__cause__, openai.BadRequestError):
                raise NotSupportedError(
                    f"{self.name} rejected a logprobs request ({error.__cause__.message}); use a "
                    "server that returns logprobs, or a score function that needs none"
                ) from error
            raise
        if not first:
            raise NotSupportedError(
                f"{self.name} returned no logprobs; use a server that supports them (vLLM, "
                "llama.cpp server, ups serve-llm) or a score function that needs none"
            )
        usage = response.usage
        return ChoiceDistribution(
            names,
            combine_token_logprobs(names, first),
            prompt_tokens=usage.prompt_tokens if usage else 0,
            completion_tokens=usage.completion_tokens if usage else 0,
        )


def _chat_tokens(logprobs: Any) -> tuple[GeneratedToken, ...]:
    """The chat API's per-token log-probabilities (``logprobs.content``) as tokens."""
    content = (logprobs.content if logprobs else None) or []
    return tuple(
        GeneratedToken(
            t.token, float(t.logprob), tuple((a.token, float(a.logprob)) for a in t.top_logprobs)
        )
        for t in content
    )


def _completion_tokens(logprobs: Any) -> tuple[GeneratedToken, ...]:
    """The legacy completions API's parallel lists (``tokens``, ``token_logprobs``,
    ``top_logprobs``) as tokens."""
    if not logprobs or not logprobs.tokens:
        return ()
    tops = logprobs.top_logprobs or [{}] * len(logprobs.tokens)
    return tuple(
        GeneratedToken(token, float(logprob), tuple((k, float(v)) for k, v in top.items()))
        for token, logprob, top in zip(logprobs.tokens, logprobs.token_logprobs, tops, strict=True)
    )
