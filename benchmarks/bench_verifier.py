"""Speed of the verifier's score functions on the local backend.

For each score function, scores a two-phase episode of the PnP Cup task (grasp, then place,
under one ambiguous instruction) ``--repeats`` times with a fresh score function and a fresh
response cache, then replays it from the filled cache. Reports, per query: requests and tokens,
the median latency, the latency when every reply comes from the cache, and the time spent
outside the model's forward passes (prompt rendering, tokenisation, decoding, parsing, SQLite)
as a share of the model's own time (target: under 10%). ``bayesian_intent`` is also shown split
into the first query of an instruction (which hypothesises the intents) and a later one (which
reuses them).

Run:  .venv/bin/python benchmarks/bench_verifier.py [--repeats 3] [--scores vanilla,logits]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from ups.tasks.templates import phase_templates
from ups.types import Query
from ups.verify.backends.base import ChoiceDistribution, Completion, Prompt
from ups.verify.backends.local import LocalBackend
from ups.verify.cache import cached
from ups.verify.errors import VerifierReplyError
from ups.verify.scores import SCORE_FUNCTIONS, score_function

INSTRUCTION = "put the cup away"
GRASP, PLACE = phase_templates("pnp_cup", "grasp"), phase_templates("pnp_cup", "place")
EPISODE = (
    Query.from_narrations(INSTRUCTION, [o.text for o in GRASP.outcomes], phase="grasp"),
    Query.from_narrations(INSTRUCTION, [o.text for o in PLACE.outcomes], phase="place"),
)


class CountingBackend:
    """Forwards to a real backend and counts what it is asked, failed scores included."""

    def __init__(self, inner: LocalBackend) -> None:
        self.inner = inner
        self.name, self.model = inner.name, inner.model
        self.calls = self.prompt_tokens = self.completion_tokens = 0

    def _count(self, result: Completion | ChoiceDistribution) -> None:
        self.calls += 1
        self.prompt_tokens += result.prompt_tokens
        self.completion_tokens += result.completion_tokens

    def complete(self, prompt: Prompt, **kwargs: object) -> Completion:
        result = self.inner.complete(prompt, **kwargs)  # type: ignore[arg-type]
        self._count(result)
        return result

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        result = self.inner.choice_distribution(prompt, candidates)
        self._count(result)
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
        return statistics.median(getattr(s, attribute) for s in self.cold)


def score_episode(
    name: str, local: LocalBackend, cache: Path
) -> tuple[list[Sample], CountingBackend]:
    counter = CountingBackend(local)
    scorer = score_function(name, cached(counter, cache))  # type: ignore[arg-type]
    samples = []
    for query in EPISODE:
        before = (counter.calls, counter.prompt_tokens, counter.completion_tokens)
        model_before = local.local_model.model_seconds
        start = time.perf_counter()
        failed = None
        try:
            scorer.score(query)
        except VerifierReplyError as error:
            failed = error.role
        seconds = time.perf_counter() - start
        samples.append(
            Sample(
                seconds,
                local.local_model.model_seconds - model_before,
                counter.calls - before[0],
                counter.prompt_tokens - before[1],
                counter.completion_tokens - before[2],
                failed,
            )
        )
    return samples, counter


def replay_seconds(name: str, local: LocalBackend, cache: Path) -> list[float]:
    scorer = score_function(name, cached(local, cache, "ro"))
    seconds = []
    for query in EPISODE:
        start = time.perf_counter()
        with contextlib.suppress(VerifierReplyError):
            scorer.score(query)  # an unusable reply replays (and fails) the same way
        seconds.append(time.perf_counter() - start)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scores", default=",".join(SCORE_FUNCTIONS))
    parser.add_argument("--out", type=Path, help="also write the raw samples as JSON")
    args = parser.parse_args()
    console = Console(width=120)
    start = time.perf_counter()
    local = LocalBackend.open("smollm2")
    console.print(f"local model ready in {time.perf_counter() - start:.2f} s")
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as scratch:
        for name in args.scores.split(","):
            per_phase = [Row(name), Row(name)]
            for repeat in range(args.repeats):
                cache = Path(scratch) / f"{name}-{repeat}.sqlite3"
                samples, _ = score_episode(name, local, cache)
                for row, sample in zip(per_phase, samples, strict=True):
                    row.cold.append(sample)
                console.print(
                    f"{name} repeat {repeat + 1}/{args.repeats}: "
                    + ", ".join(f"{s.seconds:.2f} s" for s in samples)
                    + "".join(f" [failed: {s.failed}]" for s in samples if s.failed)
                )
            for _ in range(args.repeats):
                for row, seconds in zip(per_phase, replay_seconds(name, local, cache), strict=True):
                    row.hit_seconds.append(seconds)
            both = Row(
                name,
                per_phase[0].cold + per_phase[1].cold,
                per_phase[0].hit_seconds + per_phase[1].hit_seconds,
            )
            rows.append(both)
            if name == "bayesian_intent":
                per_phase[0].name = "  first query (new instruction)"
                per_phase[1].name = "  later query (intents reused)"
                rows += per_phase
    table = Table(title=f"score functions on local:smollm2, {args.repeats} repeats, per query")
    for column in (
        "score",
        "calls",
        "prompt tok",
        "compl. tok",
        "latency s",
        "cache hit ms",
        "outside model",
        "unparsed",
    ):
        table.add_column(column, justify="left" if column == "score" else "right")
    for row in rows:
        model = row.median("model_seconds")
        outside = (row.median("seconds") - model) / model if model > 0 else float("nan")
        failures = sum(s.failed is not None for s in row.cold)
        table.add_row(
            row.name,
            f"{row.median('calls'):.1f}",
            f"{row.median('prompt_tokens'):.0f}",
            f"{row.median('completion_tokens'):.0f}",
            f"{row.median('seconds'):.2f}",
            f"{1000 * statistics.median(row.hit_seconds):.2f}",
            f"{100 * outside:.1f}%",
            f"{failures}/{len(row.cold)}",
        )
    console.print(table)
    console.print(
        "'outside model' = (latency - time in forward passes) / time in forward passes; "
        "'unparsed' = queries whose replies stayed unusable after the corrective follow-ups "
        "(the score raised VerifierReplyError)"
    )
    if args.out:
        args.out.write_text(json.dumps([asdict(r) for r in rows], indent=1))


if __name__ == "__main__":
    main()
