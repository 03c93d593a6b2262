"""The OpenAI-compatible backend with the real ``openai`` SDK over loopback.

Against ``ups serve-llm``'s server (the local model behind HTTP): replies and token counts must
equal the local backend's, and logprobs must equal a direct forward pass. Against small fake
servers: retries on 429/5xx with backoff, no retry on 4xx, and NotSupported without logprobs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import openai
import pytest
import torch

from ups.verify.backends.base import Message
from ups.verify.backends.local import LocalBackend, LocalModel
from ups.verify.backends.openai_compat import OpenAIBackend
from ups.verify.backends.retry import RetryPolicy
from ups.verify.errors import BackendError, NotSupportedError
from ups.verify.server import OpenAICompatibleServer

CHAT = (Message("system", "Answer briefly."), Message("user", "Which letter comes first: A or B?"))


def test_chat_replies_equal_the_local_backend(
    llm_server: OpenAICompatibleServer, local_backend: LocalBackend
) -> None:
    remote = OpenAIBackend(llm_server.url, "smollm2")
    assert remote.name == f"openai:{llm_server.url}#smollm2"
    over_http = remote.complete(CHAT, max_tokens=6)
    direct = local_backend.complete(CHAT, max_tokens=6)
    assert over_http.text == direct.text
    assert (over_http.prompt_tokens, over_http.completion_tokens) == (
        direct.prompt_tokens,
        direct.completion_tokens,
    )
    assert over_http.finish_reason == direct.finish_reason


def test_raw_completions_with_stop(
    llm_server: OpenAICompatibleServer, local_model: LocalModel
) -> None:
    remote = OpenAIBackend(llm_server.url, "smollm2")
    reply = remote.complete("1, 2, 3, 4,", max_tokens=8, stop=[" 7"])
    expected = local_model.generate("1, 2, 3, 4,", max_tokens=8, stop=[" 7"])
    assert reply.text == expected.text and " 7" not in reply.text
    assert reply.finish_reason == "stop"
    seeded = [remote.complete(CHAT, temperature=1.2, max_tokens=5, seed=11).text for _ in range(2)]
    assert seeded[0] == seeded[1]


def test_token_alternatives_over_http_equal_the_local_backends(
    llm_server: OpenAICompatibleServer, local_backend: LocalBackend
) -> None:
    remote = OpenAIBackend(llm_server.url, "smollm2")
    for prompt in (CHAT, "1, 2, 3, 4,"):
        over_http = remote.complete(prompt, max_tokens=5, top_logprobs=4)
        direct = local_backend.complete(prompt, max_tokens=5, top_logprobs=4)
        assert over_http.text == direct.text and len(over_http.tokens) == len(direct.tokens)
        for ours, theirs in zip(over_http.tokens, direct.tokens, strict=True):
            assert ours.text == theirs.text
            assert ours.logprob == pytest.approx(theirs.logprob, abs=1e-5)
            assert [t for t, _ in ours.top] == [t for t, _ in theirs.top]
    assert remote.complete(CHAT, max_tokens=3).tokens == ()


def direct_top_logprobs(model: LocalModel, ids: list[int], k: int = 20) -> dict[str, list[float]]:
    """The k most likely next tokens from a forward pass done here, grouped by stripped text."""
    with torch.inference_mode():
        logits = model._model(input_ids=torch.tensor([ids])).logits[0, -1].double()
    values, indices = torch.topk(torch.log_softmax(logits, dim=-1), k)
    grouped: dict[str, list[float]] = {}
    for value, index in zip(values.tolist(), indices.tolist(), strict=True):
        grouped.setdefault(model._tokenizer.decode([index]).strip(), []).append(value)
    return grouped


@pytest.mark.parametrize("as_chat", [True, False])
def test_choice_distribution_from_logprobs(
    llm_server: OpenAICompatibleServer, local_model: LocalModel, as_chat: bool
) -> None:
    remote = OpenAIBackend(llm_server.url, "smollm2")
    prompt: Any = CHAT if as_chat else "Question: which letter comes first, A or B?\nAnswer:"
    candidates = ["A", "B", "Zebra"]
    dist = remote.choice_distribution(prompt, candidates)
    ids = local_model.encode(prompt)
    top = direct_top_logprobs(local_model, ids)
    for candidate, value in zip(candidates, dist.logprobs, strict=True):
        if candidate not in top:
            assert value is None
        else:
            assert value == pytest.approx(
                float(torch.logsumexp(torch.tensor(top[candidate]), 0)), abs=1e-4
            )
    assert dist.logprobs[0] is not None and dist.logprobs[2] is None
    assert dist.prompt_tokens == len(ids)


def test_unknown_model_is_a_clear_error(llm_server: OpenAICompatibleServer) -> None:
    with pytest.raises(BackendError, match=r"HTTP 404.*is not served here"):
        OpenAIBackend(llm_server.url, "gpt-9").complete(CHAT, max_tokens=2)


def test_remote_hosts_need_a_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(BackendError, match="set the OPENAI_API_KEY"):
        OpenAIBackend("https://api.example.com/v1", "m")
    monkeypatch.setenv("MY_KEY", "k")
    OpenAIBackend("https://api.example.com/v1", "m", api_key_env="MY_KEY")  # no request is made


# --- fake servers for failure modes ---------------------------------------------------------

CANNED_CHAT = {
    "id": "chatcmpl-1",
    "object": "chat.completion",
    "created": 1,
    "model": "m",
    "choices": [
        {
            "index": 0,
            "message": {"role": "assistant", "content": "B"},
            "logprobs": None,
            "finish_reason": "stop",
        }
    ],
    "usage": {"prompt_tokens": 12, "completion_tokens": 1, "total_tokens": 13},
}


class FakeScriptedServer:
    """Answers each request with the next scripted (status, body, headers)."""

    def __init__(self, script: list[tuple[int, dict[str, Any], dict[str, str]]]) -> None:
        self.script = script
        self.requests: list[dict[str, Any]] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers["Content-Length"]))
                outer.requests.append(json.loads(body))
                status, payload, headers = outer.script.pop(0)
                data = json.dumps(payload).encode()
                self.send_response(status)
                for name, value in {"Content-Type": "application/json", **headers}.items():
                    self.send_header(name, value)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def fake_server() -> Iterator[Callable[..., FakeScriptedServer]]:
    made: list[FakeScriptedServer] = []

    def make(script: list[tuple[int, dict[str, Any], dict[str, str]]]) -> FakeScriptedServer:
        made.append(FakeScriptedServer(script))
        return made[-1]

    yield make
    for server in made:
        server.close()


def error(status: int, message: str) -> dict[str, Any]:
    return {"error": {"message": message, "type": "error", "code": status}}


def test_retries_rate_limits_and_server_errors(fake_server: Any) -> None:
    server = fake_server(
        [
            (429, error(429, "slow down"), {"Retry-After": "0.25"}),
            (503, error(503, "overloaded"), {}),
            (200, CANNED_CHAT, {}),
        ]
    )
    waits: list[float] = []
    policy = RetryPolicy(max_attempts=4, initial_delay=0.01, max_delay=1.0)
    backend = OpenAIBackend(server.url, "m", retry=policy, sleep=waits.append)
    completion = backend.complete(CHAT, max_tokens=3)
    assert (completion.text, completion.prompt_tokens, completion.completion_tokens) == ("B", 12, 1)
    assert len(server.requests) == 3
    assert waits == [0.25, 0.02]  # Retry-After honoured, then the backoff's second step
    assert server.requests[0]["messages"][1] == {"role": "user", "content": CHAT[1].content}
    assert server.requests[0]["max_tokens"] == 3 and server.requests[0]["temperature"] == 0.0


def test_gives_up_on_persistent_errors_and_never_retries_bad_requests(fake_server: Any) -> None:
    server = fake_server([(500, error(500, "boom"), {})] * 3)
    backend = OpenAIBackend(
        server.url, "m", retry=RetryPolicy(max_attempts=3), sleep=lambda _: None
    )
    with pytest.raises(BackendError, match=r"after 3 attempt.*HTTP 500"):
        backend.complete(CHAT)
    bad = fake_server([(400, error(400, "max_tokens is too large"), {})])
    backend = OpenAIBackend(bad.url, "m", sleep=lambda _: None)
    with pytest.raises(BackendError, match=r"rejected the request: HTTP 400.*too large"):
        backend.complete(CHAT)
    assert len(bad.requests) == 1


def test_servers_without_logprobs_are_not_supported(fake_server: Any) -> None:
    server = fake_server([(200, CANNED_CHAT, {}), (400, error(400, "logprobs not supported"), {})])
    backend = OpenAIBackend(server.url, "m", sleep=lambda _: None)
    with pytest.raises(NotSupportedError, match="returned no logprobs"):
        backend.choice_distribution(CHAT, ["A", "B"])
    assert server.requests[0]["logprobs"] is True and server.requests[0]["max_tokens"] == 1
    with pytest.raises(NotSupportedError, match="rejected a logprobs request"):
        backend.choice_distribution(CHAT, ["A", "B"])
    # a reply asked with token alternatives: none given (its text stands), or the request refused
    server = fake_server([(200, CANNED_CHAT, {}), (400, error(400, "logprobs not supported"), {})])
    backend = OpenAIBackend(server.url, "m", sleep=lambda _: None)
    completion = backend.complete(CHAT, top_logprobs=5)
    assert (completion.text, completion.tokens) == ("B", ())
    assert server.requests[0]["top_logprobs"] == 5
    with pytest.raises(NotSupportedError, match="rejected a logprobs request"):
        backend.complete(CHAT, top_logprobs=5)


def test_the_serve_llm_command(tmp_path: Any) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "ups.cli.main", "serve-llm", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline()
        assert first.startswith("serving smollm2 at http://127.0.0.1:"), first
        url = first.split(" at ")[1].strip()
        client = openai.OpenAI(base_url=url, api_key="unused", max_retries=0, timeout=60)
        assert [m.id for m in client.models.list()] == ["smollm2"]
        reply = client.chat.completions.create(
            model="smollm2", messages=[{"role": "user", "content": "Hi"}], max_tokens=2
        )
        assert reply.usage is not None and reply.usage.completion_tokens <= 2
    finally:
        process.terminate()
        process.wait(timeout=30)
