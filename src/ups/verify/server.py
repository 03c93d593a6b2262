"""An OpenAI-compatible HTTP API over a local model (``ups serve-llm``).

Serves ``GET /v1/models``, ``POST /v1/chat/completions`` and ``POST /v1/completions`` (with
``logprobs``), so that any OpenAI client, including this package's ``openai:`` backend, can use
the embedded model. It binds to the loopback interface by default and handles one generation at
a time (the model is not re-entrant); concurrent requests queue.
"""

from __future__ import annotations

import json
import logging
import secrets
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, TypeVar

from ups.verify.backends.base import MAX_TOP_LOGPROBS, Message, Prompt, Role
from ups.verify.backends.local import Generation, LocalModel

logger = logging.getLogger(__name__)
T = TypeVar("T")

MAX_BODY_BYTES = 4 << 20


class RequestError(Exception):
    """A request the server refuses, with the HTTP status and OpenAI error type to send."""

    def __init__(
        self,
        message: str,
        status: HTTPStatus = HTTPStatus.BAD_REQUEST,
        kind: str = "invalid_request_error",
        param: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.status = status
        self.kind = kind
        self.param = param


def _get(body: Mapping[str, Any], name: str, kinds: type | tuple[type, ...], default: T) -> T:
    """``body[name]`` checked against ``kinds`` (JSON booleans are not accepted as numbers)."""
    value = body.get(name, default)
    if value is None:
        return default
    allowed = kinds if isinstance(kinds, tuple) else (kinds,)
    if not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed):
        raise RequestError(f"'{name}' has the wrong type: {type(value).__name__}", param=name)
    return value  # type: ignore[return-value]


def _stop(body: Mapping[str, Any]) -> tuple[str, ...]:
    stop = body.get("stop")
    if stop is None:
        return ()
    if isinstance(stop, str):
        return (stop,)
    if isinstance(stop, list) and all(isinstance(s, str) and s for s in stop) and len(stop) <= 4:
        return tuple(stop)
    raise RequestError("'stop' must be a string or a list of at most 4 strings", param="stop")


def _content(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, list):
        parts = []
        for part in value:
            if not (isinstance(part, dict) and part.get("type") == "text"):
                raise RequestError("only text message content is supported", param="messages")
            parts.append(str(part.get("text", "")))
        return "".join(parts)
    raise RequestError("message content must be a string or a list of text parts")


_ROLES: dict[str, Role] = {
    "system": "system",
    "developer": "system",
    "user": "user",
    "assistant": "assistant",
}


def _messages(body: Mapping[str, Any]) -> tuple[Message, ...]:
    raw = body.get("messages")
    if not isinstance(raw, list) or not raw:
        raise RequestError("'messages' must be a non-empty list", param="messages")
    messages = []
    for item in raw:
        if not isinstance(item, dict):
            raise RequestError("each message must be an object", param="messages")
        role = _ROLES.get(str(item.get("role")))
        if role is None:
            raise RequestError(f"unsupported message role {item.get('role')!r}", param="messages")
        messages.append(Message(role, _content(item.get("content"))))
    return tuple(messages)


def _token_bytes(text: str) -> list[int]:
    return list(text.encode("utf-8"))


class OpenAICompatibleServer:
    """Serve ``model`` at ``http://host:port/v1``; port 0 picks a free port."""

    def __init__(
        self,
        model: LocalModel,
        *,
        host: str = "127.0.0.1",
        port: int = 8000,
        model_id: str | None = None,
        api_key: str | None = None,
    ) -> None:
        self.model = model
        self.model_id = model_id or model.name
        self.api_key = api_key
        self.created = int(time.time())
        handler = _make_handler(self)
        self._httpd = ThreadingHTTPServer((host, port), handler)
        self._httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host!s}:{port}/v1"

    def serve_forever(self) -> None:
        self._httpd.serve_forever()

    def start(self) -> OpenAICompatibleServer:
        """Serve from a background thread (for tests and embedding)."""
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join()

    def __enter__(self) -> OpenAICompatibleServer:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.close()

    # --- endpoints --------------------------------------------------------------------------

    def model_object(self) -> dict[str, Any]:
        return {
            "id": self.model_id,
            "object": "model",
            "created": self.created,
            "owned_by": "ups",
        }

    def _check_model(self, body: Mapping[str, Any]) -> None:
        name = body.get("model")
        if name != self.model_id:
            raise RequestError(
                f"model {name!r} is not served here; this server serves {self.model_id!r}",
                HTTPStatus.NOT_FOUND,
                "model_not_found",
                "model",
            )
        if _get(body, "n", int, 1) != 1:
            raise RequestError("only n=1 is supported", param="n")
        if _get(body, "stream", bool, False):
            raise RequestError("streaming is not supported", param="stream")

    def _generate(
        self, prompt: Prompt, body: Mapping[str, Any], max_tokens: int, top_logprobs: int
    ) -> Generation:
        temperature = float(_get(body, "temperature", (int, float), 1.0))
        if not 0.0 <= temperature <= 2.0:
            raise RequestError("'temperature' must be between 0 and 2", param="temperature")
        if max_tokens < 1:
            raise RequestError("the token limit must be >= 1", param="max_tokens")
        seed = _get(body, "seed", int, None)
        if temperature > 0 and seed is None:
            seed = secrets.randbits(63)  # an unseeded request asks for fresh randomness
        try:
            return self.model.generate(
                prompt,
                temperature=temperature,
                max_tokens=max_tokens,
                stop=_stop(body),
                seed=seed,
                top_logprobs=top_logprobs,
            )
        except ValueError as error:
            raise RequestError(str(error)) from error

    @staticmethod
    def _usage(generation: Generation) -> dict[str, int]:
        completion = generation.completion_tokens
        return {
            "prompt_tokens": generation.prompt_tokens,
            "completion_tokens": completion,
            "total_tokens": generation.prompt_tokens + completion,
        }

    def chat_completions(self, body: Mapping[str, Any]) -> dict[str, Any]:
        self._check_model(body)
        messages = _messages(body)
        limit = _get(body, "max_completion_tokens", int, _get(body, "max_tokens", int, 256))
        want_logprobs = _get(body, "logprobs", bool, False)
        top = _get(body, "top_logprobs", int, 0)
        if not 0 <= top <= MAX_TOP_LOGPROBS or (top and not want_logprobs):
            raise RequestError(
                f"'top_logprobs' must be 0-{MAX_TOP_LOGPROBS} and needs 'logprobs': true",
                param="top_logprobs",
            )
        generation = self._generate(messages, body, limit, top)
        logprobs = None
        if want_logprobs:
            logprobs = {
                "content": [
                    {
                        "token": token.text,
                        "logprob": token.logprob,
                        "bytes": _token_bytes(token.text),
                        "top_logprobs": [
                            {"token": t, "logprob": lp, "bytes": _token_bytes(t)}
                            for t, lp in token.top
                        ],
                    }
                    for token in generation.tokens
                ],
                "refusal": None,
            }
        return {
            "id": f"chatcmpl-{uuid.uuid4().hex}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": self.model_id,
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": generation.text},
                    "logprobs": logprobs,
                    "finish_reason": generation.finish_reason,
                }
            ],
            "usage": self._usage(generation),
        }

    def completions(self, body: Mapping[str, Any]) -> dict[str, Any]:
        self._check_model(body)
        prompt = body.get("prompt")
        if isinstance(prompt, list) and len(prompt) == 1:
            prompt = prompt[0]
        if not isinstance(prompt, str) or not prompt:
            raise RequestError("'prompt' must be one non-empty string", param="prompt")
        if _get(body, "echo", bool, False):
            raise RequestError("'echo' is not supported", param="echo")
        top = _get(body, "logprobs", int, -1)
        if top > MAX_TOP_LOGPROBS:
            raise RequestError(f"'logprobs' must be at most {MAX_TOP_LOGPROBS}", param="logprobs")
        generation = self._generate(prompt, body, _get(body, "max_tokens", int, 16), max(top, 0))
        logprobs = None
        if top >= 0:
            offsets, position = [], len(prompt)
            for token in generation.tokens:
                offsets.append(position)
                position += len(token.text)
            logprobs = {
                "tokens": [t.text for t in generation.tokens],
                "token_logprobs": [t.logprob for t in generation.tokens],
                "top_logprobs": [dict(t.top) for t in generation.tokens],
                "text_offset": offsets,
            }
        return {
            "id": f"cmpl-{uuid.uuid4().hex}",
            "object": "text_completion",
            "created": int(time.time()),
            "model": self.model_id,
            "choices": [
                {
                    "index": 0,
                    "text": generation.text,
                    "logprobs": logprobs,
                    "finish_reason": generation.finish_reason,
                }
            ],
            "usage": self._usage(generation),
        }

    def route(self, method: str, path: str, body: Mapping[str, Any] | None) -> dict[str, Any]:
        path = path.split("?", 1)[0].rstrip("/")
        routes: dict[tuple[str, str], Callable[[], dict[str, Any]]] = {
            ("GET", "/v1/models"): lambda: {"object": "list", "data": [self.model_object()]},
            ("GET", f"/v1/models/{self.model_id}"): self.model_object,
            ("POST", "/v1/chat/completions"): lambda: self.chat_completions(body or {}),
            ("POST", "/v1/completions"): lambda: self.completions(body or {}),
        }
        handler = routes.get((method, path))
        if handler is None:
            raise RequestError(f"no route {method} {path}", HTTPStatus.NOT_FOUND, "not_found")
        return handler()


def _make_handler(server: OpenAICompatibleServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: Any) -> None:
            logger.debug("%s %s", self.address_string(), format % args)

        def _send(self, status: HTTPStatus, payload: Mapping[str, Any]) -> None:
            data = json.dumps(payload).encode("utf-8")
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def _error(self, error: RequestError) -> None:
            self._send(
                error.status,
                {
                    "error": {
                        "message": error.message,
                        "type": error.kind,
                        "param": error.param,
                        "code": error.kind,
                    }
                },
            )

        def _authorised(self) -> bool:
            if server.api_key is None:
                return True
            return self.headers.get("Authorization") == f"Bearer {server.api_key}"

        def _handle(self, method: str) -> None:
            try:
                if not self._authorised():
                    raise RequestError(
                        "invalid API key", HTTPStatus.UNAUTHORIZED, "invalid_api_key"
                    )
                body = None
                if method == "POST":
                    length = int(self.headers.get("Content-Length") or 0)
                    if length > MAX_BODY_BYTES:
                        raise RequestError("request body too large")
                    try:
                        body = json.loads(self.rfile.read(length) or b"{}")
                    except json.JSONDecodeError as error:
                        raise RequestError(f"the body is not valid JSON: {error}") from error
                    if not isinstance(body, dict):
                        raise RequestError("the body must be a JSON object")
                self._send(HTTPStatus.OK, server.route(method, self.path, body))
            except RequestError as error:
                self._error(error)
            except Exception as error:  # report, keep serving
                logger.exception("request failed")
                self._error(
                    RequestError(
                        f"internal error: {error}", HTTPStatus.INTERNAL_SERVER_ERROR, "server_error"
                    )
                )

        def do_GET(self) -> None:
            self._handle("GET")

        def do_POST(self) -> None:
            self._handle("POST")

    return Handler
