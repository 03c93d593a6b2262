"""The Gemini backend at the HTTP level: the real ``google-genai`` SDK talks to a local server
that checks each request and replays recorded responses (see ``tests/verify/data/gemini``).
One opt-in test calls the live API when a key is set."""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

from ups.types import Query
from ups.verify.backends.base import Message
from ups.verify.backends.gemini import GeminiBackend
from ups.verify.backends.retry import RetryPolicy
from ups.verify.cache import cached
from ups.verify.errors import BackendError, NotSupportedError
from ups.verify.scores import build_score_function, score_function

DATA = Path(__file__).parents[1] / "data" / "gemini"
PATH = "/v1beta/models/gemini-2.0-flash:generateContent"


def recorded(name: str) -> dict[str, Any]:
    return json.loads((DATA / f"{name}.json").read_text())


class ReplayServer:
    """Serves recorded responses in order and keeps every request (path, headers, body)."""

    def __init__(self, responses: list[tuple[int, str, dict[str, str]]]) -> None:
        self.responses = responses
        self.requests: list[tuple[str, dict[str, str], dict[str, Any]]] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append((self.path, dict(self.headers), body))
                status, name, headers = outer.responses.pop(0)
                data = json.dumps(recorded(name)).encode()
                self.send_response(status)
                for key, value in {"Content-Type": "application/json", **headers}.items():
                    self.send_header(key, value)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def backend(self, **kwargs: Any) -> GeminiBackend:
        return GeminiBackend("gemini-2.0-flash", api_key="test-key", base_url=self.url, **kwargs)

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def replay() -> Iterator[Callable[..., ReplayServer]]:
    servers: list[ReplayServer] = []

    def make(*responses: tuple[int, str, dict[str, str]] | str) -> ReplayServer:
        script = [(200, r, {}) if isinstance(r, str) else r for r in responses]
        servers.append(ReplayServer(script))
        return servers[-1]

    yield make
    for server in servers:
        server.close()


CHAT = (
    Message("system", "You score options."),
    Message("user", "Which option?"),
    Message("assistant", "A: 0.5"),
    Message("user", "Your reply could not be used."),
)


def test_generate_sends_the_documented_request(replay: Any) -> None:
    server = replay("generate_text")
    completion = server.backend().complete(CHAT, max_tokens=60, stop=["\nD"], seed=7)
    assert completion.text == "A: 0.7\nB: 0.2\nC: 0.1"
    assert (completion.prompt_tokens, completion.completion_tokens) == (118, 17)
    assert completion.finish_reason == "STOP"
    ((path, headers, body),) = server.requests
    assert path == PATH
    assert headers["x-goog-api-key"] == "test-key"
    assert body["systemInstruction"]["parts"] == [{"text": "You score options."}]
    assert [(c["role"], c["parts"][0]["text"]) for c in body["contents"]] == [
        ("user", "Which option?"),
        ("model", "A: 0.5"),
        ("user", "Your reply could not be used."),
    ]
    assert body["generationConfig"] == {
        "temperature": 0.0,
        "candidateCount": 1,
        "maxOutputTokens": 60,
        "stopSequences": ["\nD"],
        "seed": 7,
    }


def test_plain_text_prompts(replay: Any) -> None:
    server = replay("generate_text")
    server.backend().complete("Say A.", max_tokens=5)
    ((_, _, body),) = server.requests
    assert body["contents"] == [{"parts": [{"text": "Say A."}], "role": "user"}]
    assert "systemInstruction" not in body


def test_choice_distribution_from_top_candidates(replay: Any) -> None:
    server = replay("generate_logprobs")
    dist = server.backend().choice_distribution(CHAT[:2], ["A", "B", "C"])
    ((_, _, body),) = server.requests
    config = body["generationConfig"]
    assert (config["responseLogprobs"], config["logprobs"], config["maxOutputTokens"]) == (
        True,
        20,
        1,
    )
    # "A" and " A" are both the letter A: log(e^-0.35667494 + e^-3.5065579) = log(0.7 + 0.03)
    assert dist.logprobs[0] == pytest.approx(math.log(0.73), abs=1e-6)
    assert dist.logprobs[1] == pytest.approx(math.log(0.3), abs=1e-6)
    assert dist.logprobs[2] is None
    assert dist.probabilities() == pytest.approx((0.73 / 1.03, 0.3 / 1.03, 0.0), abs=1e-6)
    assert dist.prompt_tokens == 97


def test_completions_carry_their_tokens_alternatives(replay: Any) -> None:
    server = replay("generate_logprobs", "generate_text")
    completion = server.backend().complete(CHAT[:2], max_tokens=4, top_logprobs=5)
    config = server.requests[0][2]["generationConfig"]
    assert (config["responseLogprobs"], config["logprobs"]) == (True, 5)
    (token,) = completion.tokens
    assert (token.text, token.logprob) == ("A", pytest.approx(-0.35667494))
    assert [t for t, _ in token.top] == ["A", "B", " A", "The"]
    # a model that reports none: the reply without them (the caller reads its text)
    assert server.backend().complete(CHAT[:2], max_tokens=4, top_logprobs=5).tokens == ()


def test_no_logprobs_is_not_supported(replay: Any) -> None:
    server = replay("generate_text")
    with pytest.raises(NotSupportedError, match="returned no logprobs"):
        server.backend().choice_distribution(CHAT[:2], ["A", "B"])


def test_retries_quota_and_overload_errors(replay: Any) -> None:
    server = replay(
        (429, "error_429", {"Retry-After": "3"}), (503, "error_503", {}), "generate_text"
    )
    waits: list[float] = []
    backend = server.backend(retry=RetryPolicy(initial_delay=0.5), sleep=waits.append)
    assert backend.complete(CHAT, max_tokens=60).text.startswith("A: 0.7")
    assert len(server.requests) == 3
    assert waits == [3.0, 1.0]


def test_bad_requests_fail_at_once(replay: Any) -> None:
    server = replay((400, "error_400", {}))
    with pytest.raises(BackendError, match="HTTP 400: API key not valid"):
        server.backend(sleep=lambda _: None).complete(CHAT)
    assert len(server.requests) == 1
    persistent = replay(*[(503, "error_503", {})] * 2)
    backend = persistent.backend(retry=RetryPolicy(max_attempts=2), sleep=lambda _: None)
    with pytest.raises(BackendError, match=r"after 2 attempt.*overloaded"):
        backend.complete(CHAT)


def test_a_key_is_required(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("GEMINI_API_KEY", "GOOGLE_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(BackendError, match="GEMINI_API_KEY, GOOGLE_API_KEY"):
        GeminiBackend("gemini-2.0-flash")


def test_a_score_recorded_from_gemini_replays_offline(replay: Any, tmp_path: Path) -> None:
    query = Query.from_narrations(
        "put the cup in the left bin",
        ["The robot places the cup in the left bin.", "The robot places the cup in the right bin."],
    )
    server = replay("generate_text")
    recorded_score = score_function("vanilla", cached(server.backend(), tmp_path / "c.sqlite3"))
    first = recorded_score.score(query)
    assert first.probs == pytest.approx((0.7, 0.2, 0.1))
    server.close()  # nothing is listening any more: the replay must not touch the network
    replayed = score_function(
        "vanilla", cached(server.backend(), tmp_path / "c.sqlite3", "ro")
    ).score(query)
    assert replayed.probs == first.probs and replayed.usage.cache_hits == 1


@pytest.mark.network
@pytest.mark.skipif(
    not (os.environ.get("GEMINI_API_KEY") or os.environ.get("GOOGLE_API_KEY")),
    reason="needs GEMINI_API_KEY or GOOGLE_API_KEY",
)
def test_live_gemini(tmp_path: Path) -> None:
    backend = GeminiBackend("gemini-2.0-flash")
    reply = backend.complete([Message("user", "Reply with the single letter B.")], max_tokens=5)
    assert reply.text.strip().startswith("B") and reply.prompt_tokens > 0
    scorer = build_score_function("forewarn", "gemini:gemini-2.0-flash", cache_path=tmp_path / "c")
    query = Query.from_narrations(
        "put the cup in the left bin",
        ["The robot places the cup in the right bin.", "The robot places the cup in the left bin."],
    )
    assert scorer.score(query).probs == (0.0, 1.0, 0.0)
