"""The OpenAI-compatible server at the HTTP level: response shapes, logprobs, errors, auth."""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from typing import Any

import pytest

from ups.verify.backends.local import LocalModel
from ups.verify.server import OpenAICompatibleServer


def call(url: str, path: str, body: Any = None, key: str | None = None) -> tuple[int, Any]:
    data = (
        None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    )
    request = urllib.request.Request(url.removesuffix("/v1") + path, data=data)
    request.add_header("Content-Type", "application/json")
    if key is not None:
        request.add_header("Authorization", f"Bearer {key}")
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read())


def test_models(llm_server: OpenAICompatibleServer) -> None:
    status, body = call(llm_server.url, "/v1/models")
    assert status == 200 and [m["id"] for m in body["data"]] == ["smollm2"]
    assert call(llm_server.url, "/v1/models/smollm2")[1]["object"] == "model"


def test_completion_logprobs_describe_the_generated_text(
    llm_server: OpenAICompatibleServer,
) -> None:
    prompt = "The colours of the rainbow are"
    status, body = call(
        llm_server.url,
        "/v1/completions",
        {"model": "smollm2", "prompt": prompt, "max_tokens": 4, "temperature": 0, "logprobs": 3},
    )
    assert status == 200
    (choice,) = body["choices"]
    logprobs = choice["logprobs"]
    assert "".join(logprobs["tokens"]) == choice["text"]
    assert logprobs["text_offset"][0] == len(prompt)
    for token, value, top in zip(
        logprobs["tokens"], logprobs["token_logprobs"], logprobs["top_logprobs"], strict=True
    ):
        assert len(top) == 3 and top[token] == pytest.approx(value)  # greedy: the top token
    assert body["usage"]["completion_tokens"] == 4 and choice["finish_reason"] == "length"


def test_chat_logprobs(llm_server: OpenAICompatibleServer) -> None:
    status, body = call(
        llm_server.url,
        "/v1/chat/completions",
        {
            "model": "smollm2",
            "messages": [{"role": "user", "content": [{"type": "text", "text": "Hi"}]}],
            "max_completion_tokens": 2,
            "temperature": 0,
            "logprobs": True,
            "top_logprobs": 2,
        },
    )
    assert status == 200
    content = body["choices"][0]["logprobs"]["content"]
    assert 1 <= len(content) <= 2
    assert all(
        len(t["top_logprobs"]) == 2 and t["bytes"] == list(t["token"].encode()) for t in content
    )


@pytest.mark.parametrize(
    ("path", "body", "status", "fragment"),
    [
        ("/v1/chat/completions", b"{not json", 400, "not valid JSON"),
        ("/v1/chat/completions", {"model": "smollm2", "messages": []}, 400, "non-empty list"),
        (
            "/v1/chat/completions",
            {"model": "other", "messages": [{"role": "user", "content": "x"}]},
            404,
            "not served here",
        ),
        (
            "/v1/chat/completions",
            {"model": "smollm2", "stream": True, "messages": [{"role": "user", "content": "x"}]},
            400,
            "streaming",
        ),
        (
            "/v1/chat/completions",
            {"model": "smollm2", "n": 2, "messages": [{"role": "user", "content": "x"}]},
            400,
            "n=1",
        ),
        (
            "/v1/chat/completions",
            {"model": "smollm2", "top_logprobs": 3, "messages": [{"role": "user", "content": "x"}]},
            400,
            "needs 'logprobs'",
        ),
        (
            "/v1/chat/completions",
            {"model": "smollm2", "messages": [{"role": "tool", "content": "x"}]},
            400,
            "unsupported message role",
        ),
        (
            "/v1/completions",
            {"model": "smollm2", "prompt": "x", "temperature": 5},
            400,
            "between 0 and 2",
        ),
        (
            "/v1/completions",
            {"model": "smollm2", "prompt": "x", "max_tokens": True},
            400,
            "wrong type",
        ),
        (
            "/v1/completions",
            {"model": "smollm2", "prompt": "x", "max_tokens": 99999},
            400,
            "context",
        ),
        ("/v1/embeddings", {"model": "smollm2"}, 404, "no route"),
    ],
)
def test_bad_requests_get_openai_style_errors(
    llm_server: OpenAICompatibleServer, path: str, body: Any, status: int, fragment: str
) -> None:
    got, payload = call(llm_server.url, path, body)
    assert got == status
    assert fragment in payload["error"]["message"]
    assert payload["error"]["type"]


def test_api_key_is_enforced_when_configured(local_model: LocalModel) -> None:
    with OpenAICompatibleServer(local_model, port=0, api_key="secret") as server:
        assert call(server.url, "/v1/models")[0] == 401
        assert call(server.url, "/v1/models", key="wrong")[0] == 401
        assert call(server.url, "/v1/models", key="secret")[0] == 200


def test_concurrent_requests_are_served_one_at_a_time(llm_server: OpenAICompatibleServer) -> None:
    body = {"model": "smollm2", "prompt": "One, two,", "max_tokens": 3, "temperature": 0}
    results: list[tuple[int, Any]] = []
    threads = [
        threading.Thread(
            target=lambda: results.append(call(llm_server.url, "/v1/completions", body))
        )
        for _ in range(3)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert [status for status, _ in results] == [200, 200, 200]
    assert len({r["choices"][0]["text"] for _, r in results}) == 1  # same greedy reply each time
