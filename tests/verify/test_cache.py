"""The response cache: keys, the three modes, replay fidelity, concurrent processes, sharing."""

from __future__ import annotations

import io
import json
import math
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from ups.verify.backends.base import Completion, GeneratedToken, Message
from ups.verify.cache import (
    CachedBackend,
    CacheEntry,
    CacheMode,
    ResponseCache,
    cached,
    request_key,
)
from ups.verify.errors import CacheMissError, NotSupportedError

PROMPT = (Message("system", "Be brief."), Message("user", "Which option?"))


def entry(key_text: str, reply: str = "A", tokens: int = 5) -> CacheEntry:
    request = {"prompt": key_text}
    return CacheEntry(
        key=request_key("fake:scripted", "scripted", "complete", request),
        backend="fake:scripted",
        model="scripted",
        op="complete",
        request=request,
        response={"text": reply, "finish_reason": "stop"},
        prompt_tokens=tokens,
        completion_tokens=1,
    )


def test_key_depends_on_everything_that_determines_a_reply() -> None:
    base = {"prompt": "p", "temperature": 0.0, "max_tokens": 8, "stop": [], "seed": None}
    key = request_key("local:smollm2", "smollm2", "complete", base)
    assert key == request_key("local:smollm2", "smollm2", "complete", dict(reversed(base.items())))
    variants = [
        ("openai:http://h/v1#smollm2", "smollm2", "complete", base),
        ("local:smollm2", "other", "complete", base),
        ("local:smollm2", "smollm2", "choice", base),
        *(
            ("local:smollm2", "smollm2", "complete", {**base, name: value})
            for name, value in [
                ("prompt", "q"),
                ("temperature", 0.5),
                ("max_tokens", 9),
                ("stop", ["\n"]),
                ("seed", 1),
            ]
        ),
    ]
    keys = {request_key(*v) for v in variants}  # type: ignore[arg-type]
    assert key not in keys and len(keys) == len(variants)


def test_read_write_replays_without_calling_the_model(scripted: Any, tmp_path: Path) -> None:
    inner = scripted(["first reply", "second reply"])
    backend = cached(inner, tmp_path / "c.sqlite3")
    assert isinstance(backend, CachedBackend)
    fresh = backend.complete(PROMPT, max_tokens=8)
    again = backend.complete(PROMPT, max_tokens=8)
    assert (fresh.text, fresh.cached) == ("first reply", False)
    assert (again.text, again.cached) == ("first reply", True)
    assert (again.prompt_tokens, again.completion_tokens) == (
        fresh.prompt_tokens,
        fresh.completion_tokens,
    )
    assert len(inner.requests) == 1
    other = backend.complete(PROMPT, max_tokens=8, temperature=0.7, seed=3)
    assert other.text == "second reply" and len(inner.requests) == 2
    assert (backend.hits, backend.misses) == (1, 2)
    # a new connection (another run) sees the recorded replies
    reopened = cached(scripted([]), tmp_path / "c.sqlite3")
    assert reopened.complete(PROMPT, max_tokens=8).text == "first reply"


def test_token_alternatives_round_trip_under_their_own_key(scripted: Any, tmp_path: Path) -> None:
    tokens = (
        GeneratedToken("A", -0.1, (("A", -0.1), ("B", -2.4))),
        GeneratedToken(": .5", -math.inf, ()),
    )
    inner = scripted([Completion("A: .5", 7, 2, "stop", tokens=tokens), "A: .5"])
    backend = cached(inner, tmp_path / "c.sqlite3")
    fresh = backend.complete(PROMPT, max_tokens=8, top_logprobs=2)
    again = backend.complete(PROMPT, max_tokens=8, top_logprobs=2)
    assert again.cached and again.tokens == fresh.tokens == tokens
    # a request without alternatives is another request, keyed as before alternatives existed
    plain = backend.complete(PROMPT, max_tokens=8)
    assert not plain.cached and plain.tokens == () and len(inner.requests) == 2
    old_request = {
        "prompt": [m.to_dict() for m in PROMPT],
        "temperature": 0.0,
        "max_tokens": 8,
        "stop": [],
        "seed": None,
    }
    assert isinstance(backend, CachedBackend)
    assert backend.cache.get(request_key("fake:scripted", "scripted", "complete", old_request))


def test_choice_distributions_round_trip(scripted: Any, tmp_path: Path) -> None:
    inner = scripted([], logprobs={"A": -0.5, "B": -math.inf})
    backend = cached(inner, tmp_path / "c.sqlite3")
    fresh = backend.choice_distribution(PROMPT, ["A", "B", "C"])
    again = backend.choice_distribution(PROMPT, ["A", "B", "C"])
    assert again.cached and len(inner.requests) == 1
    assert again.logprobs[0] == -0.5 and again.logprobs[2] is None
    assert again.probabilities() == fresh.probabilities() == (1.0, 0.0, 0.0)


def test_item_distributions_round_trip_apart_from_choices(
    item_reader: Any, scripted: Any, tmp_path: Path
) -> None:
    inner = item_reader([], logprobs={"A": -2.0, "B": -0.1}, items=lambda m, c: [-0.1, -2.0])
    backend = cached(inner, tmp_path / "c.sqlite3")
    read = backend.item_distribution(PROMPT, ["A", "B"])
    again = backend.item_distribution(PROMPT, ["A", "B"])
    assert again.cached and not read.cached and len(inner.item_requests) == 1
    assert again.logprobs == (-0.1, -2.0)
    # the same prompt and candidates as a next-token choice are another request
    assert backend.choice_distribution(PROMPT, ["A", "B"]).logprobs == (-2.0, -0.1)
    without = cached(scripted([]), tmp_path / "other.sqlite3")
    with pytest.raises(NotSupportedError, match="cannot read listed items"):
        without.item_distribution(PROMPT, ["A", "B"])


def test_intent_distributions_round_trip_per_instruction(
    intent_reader: Any, scripted: Any, tmp_path: Path
) -> None:
    inner = intent_reader([], intents=lambda m, i, c: [-0.2, -1.7] if "left" in i else [-1.7, -0.2])
    backend = cached(inner, tmp_path / "c.sqlite3")
    read = backend.intent_distribution(PROMPT, "go left", ["A", "B"])
    again = backend.intent_distribution(PROMPT, "go left", ["A", "B"])
    assert again.cached and not read.cached and again.logprobs == (-0.2, -1.7)
    # the instruction is part of the request: another one is asked, not replayed
    assert backend.intent_distribution(PROMPT, "go right", ["A", "B"]).logprobs == (-1.7, -0.2)
    assert len(inner.intent_requests) == 2
    without = cached(scripted([]), tmp_path / "other.sqlite3")
    assert not without.reads_intents
    with pytest.raises(NotSupportedError, match="cannot read listed intents"):
        without.intent_distribution(PROMPT, "go left", ["A", "B"])


def test_reply_branches_round_trip_per_setting(
    reply_brancher: Any, scripted: Any, tmp_path: Path
) -> None:
    inner = reply_brancher([], branches=lambda m: [("1. left", -0.2), ("1. right", -1.9)])
    backend = cached(inner, tmp_path / "c.sqlite3")
    fresh = backend.reply_branches(PROMPT, max_tokens=40, min_probability=0.05, max_branches=2)
    again = backend.reply_branches(PROMPT, max_tokens=40, min_probability=0.05, max_branches=2)
    assert again.cached and not fresh.cached and len(inner.branch_requests) == 1
    assert (again.texts, again.logprobs) == (("1. left", "1. right"), (-0.2, -1.9))
    assert (again.prompt_tokens, again.completion_tokens) == (10, 3)
    # another floor or branch count is another request
    backend.reply_branches(PROMPT, max_tokens=40, min_probability=0.1, max_branches=2)
    backend.reply_branches(PROMPT, max_tokens=40, min_probability=0.05, max_branches=3)
    assert len(inner.branch_requests) == 3
    without = cached(scripted([]), tmp_path / "other.sqlite3")
    assert not without.branches_replies
    with pytest.raises(NotSupportedError, match="cannot enumerate its replies"):
        without.reply_branches(PROMPT, max_tokens=40, min_probability=0.05, max_branches=2)


def test_read_only_replays_and_refuses_misses(scripted: Any, tmp_path: Path) -> None:
    path = tmp_path / "c.sqlite3"
    cached(scripted(["recorded"]), path).complete(PROMPT, max_tokens=8)
    size = path.stat().st_size
    inner = scripted([])
    replay = cached(inner, path, "ro")
    assert replay.complete(PROMPT, max_tokens=8).text == "recorded"
    with pytest.raises(CacheMissError, match="read-only cache"):
        replay.complete(PROMPT, max_tokens=9)
    assert inner.requests == []  # the model was never asked
    assert isinstance(replay, CachedBackend)
    with pytest.raises(PermissionError):
        replay.cache.put(entry("x"))
    assert path.stat().st_size == size
    with pytest.raises(CacheMissError, match="does not exist"):
        cached(scripted([]), tmp_path / "absent.sqlite3", CacheMode.READ_ONLY)


def test_off_mode_stores_nothing(scripted: Any, tmp_path: Path) -> None:
    inner = scripted(["a", "b"])
    backend = cached(inner, tmp_path / "c.sqlite3", "off")
    assert backend is inner
    assert [backend.complete(PROMPT).text for _ in range(2)] == ["a", "b"]
    assert not (tmp_path / "c.sqlite3").exists()


def test_rejects_files_that_are_not_caches(tmp_path: Path) -> None:
    junk = tmp_path / "junk.sqlite3"
    junk.write_bytes(b"this is not a database, just some text" * 100)
    with pytest.raises(ValueError, match="not a ups response cache"):
        ResponseCache(junk)


def test_stats_export_and_import(tmp_path: Path) -> None:
    with ResponseCache(tmp_path / "a.sqlite3") as source:
        for i in range(3):
            assert source.put(entry(f"prompt {i}", tokens=10 + i))
        assert not source.put(entry("prompt 0", reply="different"))  # first write wins
        stats = source.stats()
        buffer = io.StringIO()
        assert source.export_jsonl(buffer) == 3
    assert stats.entries == 3
    (group,) = stats.groups
    assert (group.backend, group.op, group.entries, group.prompt_tokens) == (
        "fake:scripted",
        "complete",
        3,
        33,
    )
    lines = buffer.getvalue().splitlines()
    with ResponseCache(tmp_path / "b.sqlite3") as target:
        target.put(entry("prompt 1", reply="other reply"))
        report = target.import_jsonl([*lines, lines[0], ""])
        assert (report.inserted, report.already_present, report.conflicting) == (2, 1, 1)
        assert {e.request["prompt"]: e.response["text"] for e in target.entries()} == {
            "prompt 0": "A",
            "prompt 1": "other reply",
            "prompt 2": "A",
        }
        tampered = json.loads(lines[2])
        tampered["request"]["prompt"] = "edited"
        with pytest.raises(ValueError, match=r"line 2 .* does not match its request"):
            target.import_jsonl([lines[0], json.dumps(tampered)])


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from ups.verify.cache import CacheEntry, ResponseCache, request_key

    path, name, go = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
    cache = ResponseCache(path)
    while not go.exists():
        time.sleep(0.001)
    for i in range(300):
        prompt = f"shared {i}" if i % 3 == 0 else f"{name} {i}"
        request = {"prompt": prompt}
        cache.put(CacheEntry(
            key=request_key("fake", "m", "complete", request), backend="fake", model="m",
            op="complete", request=request, response={"text": name}, prompt_tokens=1,
            completion_tokens=1,
        ))
    cache.close()
    """
)


def test_two_processes_write_concurrently(tmp_path: Path) -> None:
    path, go = tmp_path / "shared.sqlite3", tmp_path / "go"
    ResponseCache(path).close()
    writers = [
        subprocess.Popen([sys.executable, "-c", WRITER, str(path), name, str(go)])
        for name in ("first", "second")
    ]
    time.sleep(0.5)
    go.touch()
    assert [w.wait(timeout=120) for w in writers] == [0, 0]
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert db.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    with ResponseCache(path, read_only=True) as cache:
        prompts = [e.request["prompt"] for e in cache.entries()]
    # 100 shared prompts (each stored once, by whichever process won) + 200 own per process
    assert len(prompts) == len(set(prompts)) == 100 + 2 * 200
