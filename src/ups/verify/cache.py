"""The response cache: every language-model call, keyed by what determines its reply.

A SQLite database maps a hash of (backend spec, model, operation, prompt, sampling parameters)
to the reply and its token counts. Modes:

- ``rw`` (default): replay a stored reply, otherwise call the model and store its reply;
- ``ro``: replay only; a request that was never recorded raises :class:`CacheMissError`, which
  proves that a result was computed from recorded replies alone;
- ``off``: call the model every time and store nothing.

The database runs in WAL mode with a busy timeout, so several processes (parallel benchmark
jobs) can read and write it at once; a key is inserted at most once (``INSERT OR IGNORE``).
``export_jsonl`` / ``import_jsonl`` move recorded replies between machines.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, TextIO

from ups.config import SettingError
from ups.verify.backends.base import (
    Backend,
    ChoiceDistribution,
    Completion,
    GeneratedToken,
    IntentReader,
    ItemReader,
    Prompt,
    ReplyBrancher,
    ReplyBranches,
    check_branching,
    check_candidates,
    check_sampling,
    prompt_to_json,
)
from ups.verify.errors import CacheMissError, NotSupportedError
from ups.verify.paths import default_response_cache_path

SCHEMA_VERSION = 1
_SCHEMA = """
CREATE TABLE IF NOT EXISTS responses (
    key TEXT PRIMARY KEY,
    backend TEXT NOT NULL,
    model TEXT NOT NULL,
    op TEXT NOT NULL,
    request TEXT NOT NULL,
    response TEXT NOT NULL,
    prompt_tokens INTEGER NOT NULL,
    completion_tokens INTEGER NOT NULL,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
"""
_COLUMNS = "key, backend, model, op, request, response, prompt_tokens, completion_tokens, created"


class CacheMode(StrEnum):
    READ_WRITE = "rw"
    READ_ONLY = "ro"
    OFF = "off"


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def request_key(backend: str, model: str, op: str, request: Mapping[str, Any]) -> str:
    """The cache key: SHA-256 of the canonical JSON of everything that determines a reply."""
    payload = _canonical({"backend": backend, "model": model, "op": op, "request": request})
    return hashlib.sha256(payload.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class CacheEntry:
    """One recorded reply (``response`` is the operation's JSON result)."""

    key: str
    backend: str
    model: str
    op: str
    request: Mapping[str, Any]
    response: Mapping[str, Any]
    prompt_tokens: int
    completion_tokens: int
    created: float = field(default_factory=time.time)

    def to_dict(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "backend": self.backend,
            "model": self.model,
            "op": self.op,
            "request": dict(self.request),
            "response": dict(self.response),
            "prompt_tokens": self.prompt_tokens,
            "completion_tokens": self.completion_tokens,
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CacheEntry:
        missing = [name for name in cls.__dataclass_fields__ if name not in data]
        if missing:
            raise ValueError(f"cache entry lacks the fields {missing}")
        entry = cls(
            key=str(data["key"]),
            backend=str(data["backend"]),
            model=str(data["model"]),
            op=str(data["op"]),
            request=dict(data["request"]),
            response=dict(data["response"]),
            prompt_tokens=int(data["prompt_tokens"]),
            completion_tokens=int(data["completion_tokens"]),
            created=float(data["created"]),
        )
        expected = request_key(entry.backend, entry.model, entry.op, entry.request)
        if entry.key != expected:
            raise ValueError(
                f"cache entry key {entry.key[:12]}... does not match its request "
                f"(expected {expected[:12]}...): the entry was edited or corrupted"
            )
        return entry


@dataclass(frozen=True)
class CacheGroupStats:
    backend: str
    model: str
    op: str
    entries: int
    prompt_tokens: int
    completion_tokens: int


@dataclass(frozen=True)
class CacheStats:
    path: Path
    entries: int
    size_bytes: int
    groups: tuple[CacheGroupStats, ...]
    oldest: float | None
    newest: float | None


@dataclass(frozen=True)
class ImportReport:
    """``conflicting`` entries had a different stored reply; the existing one was kept."""

    inserted: int
    already_present: int
    conflicting: int


class ResponseCache:
    """A connection to one cache database (thread-safe within a process)."""

    def __init__(self, path: Path | str | None = None, *, read_only: bool = False) -> None:
        self.path = Path(path) if path is not None else default_response_cache_path()
        self.read_only = read_only
        if read_only and not self.path.is_file():
            raise CacheMissError(
                f"read-only response cache {self.path} does not exist: record the replies "
                "first (cache mode rw), or import them with `ups cache import`"
            )
        try:
            self._db = self._connect()
        except sqlite3.DatabaseError as error:
            raise ValueError(f"{self.path} is not a ups response cache ({error})") from error
        self._lock = threading.Lock()
        self._check_schema()

    def _connect(self) -> sqlite3.Connection:
        if self.read_only:
            uri = f"{self.path.resolve().as_uri()}?mode=ro"
            db = sqlite3.connect(uri, uri=True, timeout=60.0, check_same_thread=False)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            db = sqlite3.connect(
                self.path, timeout=60.0, isolation_level=None, check_same_thread=False
            )
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")
            db.executescript(_SCHEMA)
            db.execute(
                "INSERT OR IGNORE INTO meta (name, value) VALUES ('schema_version', ?)",
                (str(SCHEMA_VERSION),),
            )
        db.execute("PRAGMA busy_timeout=60000")
        return db

    def _check_schema(self) -> None:
        try:
            row = self._db.execute(
                "SELECT value FROM meta WHERE name = 'schema_version'"
            ).fetchone()
        except sqlite3.DatabaseError as error:
            raise ValueError(f"{self.path} is not a ups response cache ({error})") from error
        if row is None or int(row[0]) != SCHEMA_VERSION:
            raise ValueError(
                f"{self.path} has cache schema {row[0] if row else 'unknown'}, this version of "
                f"ups reads schema {SCHEMA_VERSION}: export it with the version that wrote it"
            )

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> ResponseCache:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    @staticmethod
    def _entry(row: Sequence[Any]) -> CacheEntry:
        return CacheEntry(
            key=row[0],
            backend=row[1],
            model=row[2],
            op=row[3],
            request=json.loads(row[4]),
            response=json.loads(row[5]),
            prompt_tokens=int(row[6]),
            completion_tokens=int(row[7]),
            created=float(row[8]),
        )

    def get(self, key: str) -> CacheEntry | None:
        with self._lock:
            row = self._db.execute(
                f"SELECT {_COLUMNS} FROM responses WHERE key = ?", (key,)
            ).fetchone()
        return None if row is None else self._entry(row)

    def put(self, entry: CacheEntry) -> bool:
        """Store ``entry`` unless its key is present; returns whether it was inserted."""
        if self.read_only:
            raise PermissionError(f"response cache {self.path} is open read-only")
        with self._lock:
            cursor = self._db.execute(
                f"INSERT OR IGNORE INTO responses ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    entry.key,
                    entry.backend,
                    entry.model,
                    entry.op,
                    _canonical(entry.request),
                    _canonical(entry.response),
                    entry.prompt_tokens,
                    entry.completion_tokens,
                    entry.created,
                ),
            )
        return cursor.rowcount == 1

    def __len__(self) -> int:
        with self._lock:
            (count,) = self._db.execute("SELECT COUNT(*) FROM responses").fetchone()
        return int(count)

    def entries(self) -> Iterator[CacheEntry]:
        """All entries, oldest first."""
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM responses ORDER BY created, key"
            ).fetchall()
        return (self._entry(row) for row in rows)

    def stats(self) -> CacheStats:
        with self._lock:
            groups = self._db.execute(
                "SELECT backend, model, op, COUNT(*), SUM(prompt_tokens), SUM(completion_tokens) "
                "FROM responses GROUP BY backend, model, op ORDER BY backend, model, op"
            ).fetchall()
            count, oldest, newest = self._db.execute(
                "SELECT COUNT(*), MIN(created), MAX(created) FROM responses"
            ).fetchone()
        size = sum(p.stat().st_size for p in (self.path, Path(f"{self.path}-wal")) if p.exists())
        return CacheStats(
            path=self.path,
            entries=int(count),
            size_bytes=size,
            groups=tuple(
                CacheGroupStats(b, m, o, int(n), int(pt), int(ct)) for b, m, o, n, pt, ct in groups
            ),
            oldest=oldest,
            newest=newest,
        )

    def export_jsonl(self, out: TextIO) -> int:
        """Write every entry as one JSON line; returns how many were written."""
        written = 0
        for entry in self.entries():
            out.write(_canonical(entry.to_dict()) + "\n")
            written += 1
        return written

    def import_jsonl(self, lines: Iterable[str]) -> ImportReport:
        """Add the entries of an export; existing keys keep their stored reply."""
        inserted = present = conflicting = 0
        for number, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                entry = CacheEntry.from_dict(json.loads(line))
            except (ValueError, TypeError, KeyError) as error:
                raise ValueError(
                    f"line {number} of the import is not a cache entry: {error}"
                ) from error
            if self.put(entry):
                inserted += 1
                continue
            existing = self.get(entry.key)
            if existing is not None and _canonical(existing.response) == _canonical(entry.response):
                present += 1
            else:
                conflicting += 1
        return ImportReport(inserted, present, conflicting)


class CachedBackend:
    """A backend whose calls go through a :class:`ResponseCache` (modes ``rw`` and ``ro``)."""

    def __init__(self, backend: Backend, cache: ResponseCache) -> None:
        self.inner = backend
        self.cache = cache
        self.hits = 0
        self.misses = 0

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def model(self) -> str:
        return self.inner.model

    def _lookup(self, op: str, request: dict[str, Any]) -> tuple[str, CacheEntry | None]:
        key = request_key(self.name, self.model, op, request)
        entry = self.cache.get(key)
        if entry is not None:
            self.hits += 1
            return key, entry
        self.misses += 1
        if self.cache.read_only:
            excerpt = _canonical(request)[:300]
            raise CacheMissError(
                f"no recorded reply in read-only cache {self.cache.path} for {op} on "
                f"{self.name}: {excerpt}. Record it first with cache mode rw."
            )
        return key, None

    def _store(
        self,
        key: str,
        op: str,
        request: dict[str, Any],
        response: dict[str, Any],
        result: Completion | ChoiceDistribution | ReplyBranches,
    ) -> None:
        """Record one answered request with the token counts of its original computation."""
        self.cache.put(
            CacheEntry(
                key=key,
                backend=self.name,
                model=self.model,
                op=op,
                request=request,
                response=response,
                prompt_tokens=result.prompt_tokens,
                completion_tokens=result.completion_tokens,
            )
        )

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
        request: dict[str, Any] = {
            "prompt": prompt_to_json(prompt),
            "temperature": float(temperature),
            "max_tokens": int(max_tokens),
            "stop": list(stops),
            "seed": seed,
        }
        if top_logprobs:
            # only then: the keys of replies recorded without alternatives stay as they were
            request["top_logprobs"] = int(top_logprobs)
        key, entry = self._lookup("complete", request)
        if entry is not None:
            return Completion(
                text=str(entry.response["text"]),
                prompt_tokens=entry.prompt_tokens,
                completion_tokens=entry.completion_tokens,
                finish_reason=entry.response.get("finish_reason"),
                cached=True,
                tokens=tuple(GeneratedToken.from_dict(t) for t in entry.response.get("tokens", ())),
            )
        completion = self.inner.complete(
            prompt,
            temperature=temperature,
            max_tokens=max_tokens,
            stop=stops,
            seed=seed,
            top_logprobs=top_logprobs,
        )
        response: dict[str, Any] = {
            "text": completion.text,
            "finish_reason": completion.finish_reason,
        }
        if top_logprobs:
            response["tokens"] = [t.to_dict() for t in completion.tokens]
        self._store(key, "complete", request, response, completion)
        return completion

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        return self._distribution("choice", prompt, candidates)

    @property
    def reads_items(self) -> bool:
        return isinstance(self.inner, ItemReader) and self.inner.reads_items

    def item_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        """The inner backend's item reading (see :class:`ItemReader`), through the cache."""
        if not self.reads_items:
            raise NotSupportedError(f"{self.inner.name} cannot read listed items")
        return self._distribution("items", prompt, candidates)

    @property
    def reads_intents(self) -> bool:
        return isinstance(self.inner, IntentReader) and self.inner.reads_intents

    def intent_distribution(
        self, prompt: Prompt, instruction: str, candidates: Sequence[str]
    ) -> ChoiceDistribution:
        """The inner backend's intent reading (see :class:`IntentReader`), through the cache."""
        if not self.reads_intents:
            raise NotSupportedError(f"{self.inner.name} cannot read listed intents")
        return self._distribution("intents", prompt, candidates, instruction=instruction)

    @property
    def branches_replies(self) -> bool:
        return isinstance(self.inner, ReplyBrancher) and self.inner.branches_replies

    def reply_branches(
        self, prompt: Prompt, *, max_tokens: int, min_probability: float, max_branches: int
    ) -> ReplyBranches:
        """The inner backend's reply branches (see :class:`ReplyBrancher`), through the cache."""
        if not self.branches_replies:
            raise NotSupportedError(f"{self.inner.name} cannot enumerate its replies")
        check_branching(max_tokens, min_probability, max_branches)
        request = {
            "prompt": prompt_to_json(prompt),
            "max_tokens": int(max_tokens),
            "min_probability": float(min_probability),
            "max_branches": int(max_branches),
        }
        key, entry = self._lookup("branches", request)
        if entry is not None:
            return ReplyBranches(
                tuple(str(t) for t in entry.response["texts"]),
                tuple(float(v) for v in entry.response["logprobs"]),
                prompt_tokens=entry.prompt_tokens,
                completion_tokens=entry.completion_tokens,
                cached=True,
            )
        assert isinstance(self.inner, ReplyBrancher)
        branches = self.inner.reply_branches(
            prompt,
            max_tokens=max_tokens,
            min_probability=min_probability,
            max_branches=max_branches,
        )
        response = {"texts": list(branches.texts), "logprobs": list(branches.logprobs)}
        self._store(key, "branches", request, response, branches)
        return branches

    def _distribution(
        self, op: str, prompt: Prompt, candidates: Sequence[str], instruction: str | None = None
    ) -> ChoiceDistribution:
        names = check_candidates(candidates)
        request: dict[str, Any] = {"prompt": prompt_to_json(prompt), "candidates": list(names)}
        if instruction is not None:
            request["instruction"] = instruction
        key, entry = self._lookup(op, request)
        if entry is not None:
            return ChoiceDistribution(
                names,
                tuple(None if v is None else float(v) for v in entry.response["logprobs"]),
                prompt_tokens=entry.prompt_tokens,
                completion_tokens=entry.completion_tokens,
                cached=True,
            )
        if op == "items":
            assert isinstance(self.inner, ItemReader)
            distribution = self.inner.item_distribution(prompt, names)
        elif op == "intents":
            assert isinstance(self.inner, IntentReader) and instruction is not None
            distribution = self.inner.intent_distribution(prompt, instruction, names)
        else:
            distribution = self.inner.choice_distribution(prompt, names)
        # -inf has no JSON form; it is stored as a very large negative number.
        response = {"logprobs": [_json_logprob(v) for v in distribution.logprobs]}
        self._store(key, op, request, response, distribution)
        return distribution


def _json_logprob(value: float | None) -> float | None:
    if value is None:
        return None
    return max(value, -1e300)


def cached(
    backend: Backend, path: Path | str | None = None, mode: CacheMode | str = CacheMode.READ_WRITE
) -> Backend:
    """``backend`` behind the response cache at ``path`` (default: the user cache directory).

    Mode ``off`` returns ``backend`` itself.
    """
    cache_mode = CacheMode(mode)
    if cache_mode is CacheMode.OFF:
        return backend
    cache = ResponseCache(path, read_only=cache_mode is CacheMode.READ_ONLY)
    return CachedBackend(backend, cache)


def check_cache(path: Path | None, mode: str) -> CacheMode:
    """The cache mode, after checking that the cache at ``path`` can serve it.

    Commands call this before any expensive work, so that a mistyped mode or a file that is
    not a response cache is reported at once, as the setting it is, not after an hour of
    simulation.
    """
    try:
        cache_mode = CacheMode(mode)
    except ValueError:
        raise SettingError(
            "cache_mode", mode, f"must be one of {', '.join(m.value for m in CacheMode)}"
        ) from None
    if cache_mode is CacheMode.OFF:
        return cache_mode
    target = Path(path) if path is not None else default_response_cache_path()
    if target.exists():
        try:
            ResponseCache(target, read_only=True).close()
        except ValueError as error:
            raise SettingError(
                "cache", str(target), f"not a usable response cache: {error}"
            ) from None
    elif cache_mode is CacheMode.READ_ONLY:
        raise SettingError("cache", str(target), "a read-only cache must exist")
    return cache_mode
