"""Speed of the local model's forward passes: transformers against the decoder, float32 against
bfloat16, on one thread; then what that means for the score functions end to end.

Part 1 times, for a prompt of ``--prompt-tokens`` tokens, the prefill (the whole prompt, up to
the next-token logits) and then ``--steps`` one-token decode steps, greedily. "transformers" is
the forward pass LocalModel used before the decoder (a DynamicCache, logits over every prompt
position); "decoder" is :class:`~ups.verify.backends.decoder.LlamaDecoder`. Each round runs
every variant once, in an order rotated from round to round, so a slow spell on this shared
machine hits all variants alike; the table shows medians over rounds (the per-token time of a
round is the median of its steps).

Part 2 scores each query of the PnP Cup episode of ``bench_verifier.py`` with a fresh score
function and an empty response cache, for every score function in ``--scores`` and both
dtypes of ``local:smollm2`` (interleaved), ``--repeats`` times, and compares the median
latency with the project's targets.

Run:  .venv/bin/python benchmarks/bench_decoder.py [--rounds 5] [--steps 25] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from rich.console import Console
from rich.table import Table
from transformers import AutoModelForCausalLM, DynamicCache

from bench_verifier import EPISODE, Sample, fresh_scorer, timed_score
from ups.verify.backends.local import LocalBackend, LocalModel
from ups.verify.backends.weights import KNOWN_MODELS, converted_dir
from ups.verify.scores import ScoreSettings

TARGETS = {"logits": 0.3, "vanilla": 1.0, "bayesian_intent": 3.0}
"""Latency targets per verifier query on one core, in seconds."""


@dataclass
class Variant:
    """One way of running the model: ``prefill(ids, reserve)`` and ``step(token)`` each
    return the next-token logits."""

    name: str
    prefill: Callable[[list[int], int], torch.Tensor]
    step: Callable[[int], torch.Tensor]
    prefill_seconds: list[float] = field(default_factory=list)
    step_seconds: list[float] = field(default_factory=list)


class TransformersRun:
    """The forward pass LocalModel made before the decoder, kept here as the baseline."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.cache: Any = None

    def prefill(self, ids: list[int], reserve: int) -> torch.Tensor:
        self.cache = DynamicCache(config=self.model.config)
        return self._forward(torch.tensor([ids]))

    def step(self, token: int) -> torch.Tensor:
        return self._forward(torch.tensor([[token]]))

    @torch.inference_mode()
    def _forward(self, ids: torch.Tensor) -> torch.Tensor:
        output = self.model(input_ids=ids, cache=self.cache, use_cache=True)
        self.cache = output.cache
        logits: torch.Tensor = output.logits[0, -1].float()
        return logits


def variants(float32: LocalModel, bfloat16: LocalModel) -> list[Variant]:
    directory = converted_dir(KNOWN_MODELS["smollm2"])
    reference = TransformersRun(float32._model)
    bfloat16_model: Any = AutoModelForCausalLM.from_pretrained(directory, dtype=torch.bfloat16)
    halved = TransformersRun(bfloat16_model.eval())
    return [
        Variant("transformers float32", reference.prefill, reference.step),
        Variant("transformers bfloat16", halved.prefill, halved.step),
        Variant("decoder float32", _decoder_prefill(float32), float32._decoder.step),
        Variant("decoder bfloat16", _decoder_prefill(bfloat16), bfloat16._decoder.step),
    ]


def _decoder_prefill(model: LocalModel) -> Callable[[list[int], int], torch.Tensor]:
    return lambda ids, reserve: model._decoder.prefill(ids, reserve=reserve)


def time_round(variant: Variant, ids: list[int], steps: int) -> None:
    """Prefill once, then ``steps`` greedy steps; record the prefill and the median step."""
    start = time.perf_counter()
    logits = variant.prefill(ids, len(ids) + steps)
    variant.prefill_seconds.append(time.perf_counter() - start)
    durations = []
    for _ in range(steps):
        token = int(torch.argmax(logits))
        start = time.perf_counter()
        logits = variant.step(token)
        durations.append(time.perf_counter() - start)
    variant.step_seconds.append(statistics.median(durations))


def prompt_ids(model: LocalModel, tokens: int) -> list[int]:
    """``tokens`` ids of a verifier prompt: the episode's narrations, repeated to length."""
    text = " ".join(option.text for query in EPISODE for option in query.options)
    ids = model.encode(text)
    return (ids * (tokens // len(ids) + 1))[:tokens]


def kernel_table(found: Sequence[Variant], ids: list[int], rounds: int) -> Table:
    table = Table(
        title=f"forward passes, {len(ids)}-token prompt, median of {rounds} rounds, 1 thread"
    )
    for column in ("variant", "prefill s", "per token ms", "tokens/s", "token speed-up"):
        table.add_column(column, justify="left" if column == "variant" else "right")
    baseline = statistics.median(found[0].step_seconds)
    for variant in found:
        step = statistics.median(variant.step_seconds)
        table.add_row(
            variant.name,
            f"{statistics.median(variant.prefill_seconds):.3f}",
            f"{1000 * step:.1f}",
            f"{1 / step:.1f}",
            f"{baseline / step:.2f}x",
        )
    return table


def measure_kernels(
    float32: LocalModel, bfloat16: LocalModel, args: argparse.Namespace, console: Console
) -> Table:
    found = variants(float32, bfloat16)
    ids = prompt_ids(float32, args.prompt_tokens)
    for variant in found:  # warm-up: first calls allocate and pick kernels
        time_round(variant, ids, 2)
        variant.prefill_seconds.clear()
        variant.step_seconds.clear()
    for round_ in range(args.rounds):
        order = found[round_ % len(found) :] + found[: round_ % len(found)]
        for variant in order:
            time_round(variant, ids, args.steps)
        console.print(f"round {round_ + 1}/{args.rounds} done")
    return kernel_table(found, ids, args.rounds)


@dataclass
class ScoreRow:
    score: str
    dtype: str
    samples: list[Sample] = field(default_factory=list)

    def median(self, attribute: str) -> float:
        return float(statistics.median(getattr(s, attribute) for s in self.samples))


def measure_scores(
    backends: dict[str, LocalBackend], args: argparse.Namespace, console: Console
) -> Table:
    """Each query on its own (fresh score function, empty cache), dtypes interleaved."""
    rows = {
        (score, dtype): ScoreRow(score, dtype)
        for score in args.scores.split(",")
        for dtype in backends
    }
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeats):
            for (score, dtype), row in rows.items():
                for index, query in enumerate(EPISODE):
                    cache = Path(scratch) / f"{score}-{dtype}-{repeat}-{index}.sqlite3"
                    scorer, counter = fresh_scorer(score, backends[dtype], cache, ScoreSettings())
                    row.samples.append(timed_score(scorer, counter, query))
            console.print(f"score repeat {repeat + 1}/{args.repeats} done")
    return score_table(list(rows.values()), args.repeats)


def score_table(rows: Sequence[ScoreRow], repeats: int) -> Table:
    table = Table(
        title=f"score functions on local:smollm2 per query, median of {repeats} x "
        f"{len(EPISODE)} queries, 1 thread"
    )
    columns = ("score", "dtype", "calls", "prompt tok", "compl. tok", "latency s", "model s")
    for column in (*columns, "target s", "unusable"):
        table.add_column(column, justify="left" if column in ("score", "dtype") else "right")
    for row in rows:
        latency = row.median("seconds")
        target = TARGETS.get(row.score)
        verdict = (
            "" if target is None else f"{target:.1f} {'ok' if latency <= target else 'MISSED'}"
        )
        table.add_row(
            row.score,
            row.dtype,
            f"{row.median('calls'):.1f}",
            f"{row.median('prompt_tokens'):.0f}",
            f"{row.median('completion_tokens'):.0f}",
            f"{latency:.2f}",
            f"{row.median('model_seconds'):.2f}",
            verdict,
            f"{sum(s.failed is not None for s in row.samples)}/{len(row.samples)}",
        )
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds of part 1")
    parser.add_argument("--steps", type=int, default=25, help="decode steps per round")
    parser.add_argument("--prompt-tokens", type=int, default=210)
    parser.add_argument("--repeats", type=int, default=3, help="repeats of part 2")
    parser.add_argument("--scores", default="logits,vanilla,bayesian_intent")
    parser.add_argument("--skip-scores", action="store_true", help="part 1 only")
    args = parser.parse_args()
    console = Console(width=120, markup=False, highlight=False)
    console.print(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, torch threads 1")
    backends = {
        dtype: LocalBackend.open("smollm2", dtype=dtype) for dtype in ("float32", "bfloat16")
    }
    tables = [
        measure_kernels(
            backends["float32"].local_model, backends["bfloat16"].local_model, args, console
        )
    ]
    if not args.skip_scores:
        tables.append(measure_scores(backends, args, console))
    for table in tables:
        console.print(table)
    console.print(
        "'transformers' = the forward pass LocalModel used before (DynamicCache, logits at every "
        "prompt position); 'decoder' = LlamaDecoder. Part 2 latency includes corrective "
        "follow-ups ('calls'); 'unusable' = queries whose replies stayed unparseable."
    )


if __name__ == "__main__":
    main()
