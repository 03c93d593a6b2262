"""Speed of the verifier's score functions on the local backend.

For each score function, scores the two queries of a PnP Cup episode (grasp, then place, under
one ambiguous instruction) ``--repeats`` times, each with a fresh score function and an empty
response cache, then replays each from its filled cache. Reports, per query: requests and
tokens, the median latency, the latency when every reply comes from the cache, and the time
spent outside the model's forward passes (prompt rendering, tokenisation, decoding, parsing,
SQLite) as a share of the model's own time (target: under 10%). For ``bayesian_intent`` a second
row times a later query of the same instruction, which reuses the intents.

Run:  .venv/bin/python benchmarks/bench_verifier.py [--repeats 3] [--scores vanilla,logits]
      [--intent-reading head|branches|reply]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from rich.console import Console
from rich.table import Table

from ups import tasks
from ups.types import Query
from ups.verify.backends.base import ChoiceDistribution, Completion, Prompt, ReplyBranches
from ups.verify.backends.local import LocalBackend
from ups.verify.backends.spec import parse_spec
from ups.verify.cache import cached
from ups.verify.conversation import Usage
from ups.verify.errors import VerifierReplyError
from ups.verify.scores import (
    DEFAULT_INTENT_READING,
    INTENT_READING_HELP,
    INTENT_READINGS,
    SCORE_FUNCTIONS,
    ScoreFunction,
    ScoreSettings,
    score_function,
)

INSTRUCTION = "put the cup away"
EPISODE = tuple(phase.query(INSTRUCTION) for phase in tasks.get("pnp_cup").outcomes)


class CountingBackend:
    """Forwards to a real backend and counts what it is asked, failed scores included."""

    def __init__(self, inner: LocalBackend) -> None:
        self.inner = inner
        self.name, self.model = inner.name, inner.model
        self.usage = Usage()

    def complete(self, prompt: Prompt, **kwargs: object) -> Completion:
        result = self.inner.complete(prompt, **kwargs)  # type: ignore[arg-type]
        self.usage.record(result)
        return result

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        result = self.inner.choice_distribution(prompt, candidates)
        self.usage.record(result)
        return result

    @property
    def reads_items(self) -> bool:
        return self.inner.reads_items

    def item_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        result = self.inner.item_distribution(prompt, candidates)
        self.usage.record(result)
        return result

    @property
    def reads_intents(self) -> bool:
        return self.inner.reads_intents

    def intent_distribution(
        self, prompt: Prompt, instruction: str, candidates: Sequence[str]
    ) -> ChoiceDistribution:
        result = self.inner.intent_distribution(prompt, instruction, candidates)
        self.usage.record(result)
        return result

    @property
    def branches_replies(self) -> bool:
        return self.inner.branches_replies

    def reply_branches(
        self, prompt: Prompt, *, max_tokens: int, min_probability: float, max_branches: int
    ) -> ReplyBranches:
        result = self.inner.reply_branches(
            prompt,
            max_tokens=max_tokens,
            min_probability=min_probability,
            max_branches=max_branches,
        )
        self.usage.record(result)
        return result


@dataclass
class Sample:
    seconds: float
    model_seconds: float
    calls: int
    prompt_tokens: int
    completion_tokens: int
    failed: str | None


@dataclass
class Row:
    name: str
    cold: list[Sample] = field(default_factory=list)
    hit_seconds: list[float] = field(default_factory=list)

    def median(self, attribute: str) -> float:
        return float(statistics.median(getattr(s, attribute) for s in self.cold))


def timed_score(scorer: ScoreFunction, counter: CountingBackend, query: Query) -> Sample:
    """Score one query, measuring wall time, model time and requests (replayed ones too)."""
    local = counter.inner
    before = replace(counter.usage)
    model_before = local.local_model.model_seconds
    start = time.perf_counter()
    failed = None
    try:
        scorer.score(query)
    except VerifierReplyError as error:
        failed = error.role
    return Sample(
        time.perf_counter() - start,
        local.local_model.model_seconds - model_before,
        counter.usage.calls - before.calls,
        counter.usage.prompt_tokens - before.prompt_tokens,
        counter.usage.completion_tokens - before.completion_tokens,
        failed,
    )


def fresh_scorer(
    name: str, local: LocalBackend, cache: Path, settings: ScoreSettings
) -> tuple[ScoreFunction, CountingBackend]:
    counter = CountingBackend(local)
    return score_function(name, cached(counter, cache), settings), counter


def replay_seconds(
    name: str, local: LocalBackend, cache: Path, query: Query, settings: ScoreSettings
) -> float:
    scorer = score_function(name, cached(local, cache, "ro"), settings)
    start = time.perf_counter()
    with contextlib.suppress(VerifierReplyError):
        scorer.score(query)  # an unusable reply replays (and fails) the same way
    return time.perf_counter() - start


def measure(
    name: str,
    local: LocalBackend,
    scratch: Path,
    repeats: int,
    console: Console,
    settings: ScoreSettings,
) -> Row:
    """Each query of the episode on its own: fresh score function, empty cache."""
    row = Row(name)
    for repeat in range(repeats):
        for index, query in enumerate(EPISODE):
            cache = scratch / f"{name}-{repeat}-{index}.sqlite3"
            scorer, counter = fresh_scorer(name, local, cache, settings)
            sample = timed_score(scorer, counter, query)
            row.cold.append(sample)
            row.hit_seconds.append(replay_seconds(name, local, cache, query, settings))
            failure = f" (unusable reply to {sample.failed})" if sample.failed else ""
            console.print(f"{name} {query.phase} #{repeat + 1}: {sample.seconds:.2f} s{failure}")
    return row


def measure_reuse(
    local: LocalBackend, scratch: Path, repeats: int, console: Console, settings: ScoreSettings
) -> Row:
    """The place query after the grasp query of the same instruction (intents reused)."""
    row = Row("  later query, intents reused")
    for repeat in range(repeats):
        cache = scratch / f"reuse-{repeat}.sqlite3"
        scorer, counter = fresh_scorer("bayesian_intent", local, cache, settings)
        first = timed_score(scorer, counter, EPISODE[0])
        if first.failed:
            console.print("bayesian_intent: the intents were unusable, so nothing can be reused")
            return row
        row.cold.append(timed_score(scorer, counter, EPISODE[1]))
        row.hit_seconds.append(
            replay_seconds("bayesian_intent", local, cache, EPISODE[1], settings)
        )
    return row


TARGETS = {"logits": 0.3, "vanilla": 1.0, "bayesian_intent": 3.0}
"""Latency per query on one core that the offline verifier should meet (issue targets)."""


def measure_model(
    spec: str,
    scores: Sequence[str],
    repeats: int,
    scratch: Path,
    console: Console,
    *,
    drafting: bool,
    settings: ScoreSettings,
) -> list[Row]:
    start = time.perf_counter()
    parsed = parse_spec(spec)
    local = LocalBackend.open(parsed.model, dtype=parsed.dtype)
    if not drafting:
        local.local_model.drafting = None
    console.print(f"{spec} ({local.model}) ready in {time.perf_counter() - start:.2f} s")
    rows: list[Row] = []
    for name in scores:
        folder = scratch / spec.replace(":", "_")
        rows.append(measure(name, local, folder, repeats, console, settings))
        if name == "bayesian_intent":
            rows.append(measure_reuse(local, folder, repeats, console, settings))
    for row in rows:
        row.name = f"{spec} {row.name}"
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scores", default=",".join(SCORE_FUNCTIONS))
    parser.add_argument(
        "--llm",
        default="local:smollm2,local:ups-verifier",
        help="local backends to compare, comma-separated (e.g. local:ups-verifier@bfloat16)",
    )
    parser.add_argument("--out", type=Path, help="also write the raw samples as JSON")
    parser.add_argument(
        "--no-drafting",
        action="store_true",
        help="decode one token per pass (LocalModel.drafting = None), to compare",
    )
    parser.add_argument(
        "--intent-reading", default=DEFAULT_INTENT_READING, help=INTENT_READING_HELP
    )
    args = parser.parse_args()
    if args.intent_reading not in INTENT_READINGS:
        parser.error(f"--intent-reading: use one of {', '.join(INTENT_READINGS)}")
    settings = ScoreSettings(intent_reading=args.intent_reading)
    for spec in args.llm.split(","):
        try:
            if parse_spec(spec).kind != "local":
                parser.error(f"--llm {spec}: only local backends are measured here")
        except ValueError as error:
            parser.error(f"--llm: {error}")
    console = Console(width=140, markup=False, highlight=False)
    scores = args.scores.split(",")
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.llm.split(","):
            (Path(tmp) / spec.replace(":", "_")).mkdir()
            rows += measure_model(
                spec,
                scores,
                args.repeats,
                Path(tmp),
                console,
                drafting=not args.no_drafting,
                settings=settings,
            )
    table = Table(title=f"score functions per query, one thread, median of {args.repeats}")
    for column in (
        "backend and score",
        "calls",
        "prompt tok",
        "compl. tok",
        "latency s",
        "target s",
        "cache hit ms",
        "outside model",
        "unusable",
    ):
        table.add_column(column, justify="left" if column == "backend and score" else "right")
    for row in rows:
        if not row.cold:
            table.add_row(row.name, *["n/a"] * 8)
            continue
        model = row.median("model_seconds")
        outside = (row.median("seconds") - model) / model
        failures = sum(s.failed is not None for s in row.cold)
        target = TARGETS.get(row.name.split()[-1])
        table.add_row(
            row.name,
            f"{row.median('calls'):.1f}",
            f"{row.median('prompt_tokens'):.0f}",
            f"{row.median('completion_tokens'):.0f}",
            f"{row.median('seconds'):.2f}",
            "" if target is None else f"{target:.1f}",
            f"{1000 * statistics.median(row.hit_seconds):.2f}",
            f"{100 * outside:.1f}%",
            f"{failures}/{len(row.cold)}",
        )
    console.print(table)
    console.print(
        "Each query is scored on its own (fresh score function, empty cache); calls and "
        "tokens include corrective follow-ups. 'outside model' = (latency - time in forward "
        "passes) / time in forward passes. 'unusable' = queries whose replies stayed unusable "
        "after the corrective follow-ups (the score raised VerifierReplyError)."
    )
    if args.out:
        args.out.write_text(json.dumps([asdict(r) for r in rows], indent=1))


if __name__ == "__main__":
    main()
