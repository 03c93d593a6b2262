"""Drafted greedy decoding on the local verifier: time per reply, passes, and sameness of replies.

On generated dev instructions of every task (the training generator with ``--seed``, default
777, not the training data's 0 and not a paper instruction), the replies the verifier generates
most: the Bayesian chain's intent hypotheses (greedy list and its reply branches) and an
instruction rewrite after a clarification. Each is decoded with drafting off and with each
``DraftSettings`` variant, the variants alternating per instruction so that the shared machine's
load falls on all of them alike. Reports the model's seconds per reply (median), forward passes
per reply, and how many replies differ from the undrafted ones (they should not: a drafted
token is kept only where it is the greedy choice; a difference can only come from float
rounding at a near tie). The default settings were chosen from this table.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_drafting.py [--per-task 8]
      [--out runs/bench-drafting.json]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

from rich.console import Console
from rich.progress import track
from rich.table import Table

from ups import tasks
from ups.verify.adaptation.grammar import generate
from ups.verify.backends.drafting import DraftSettings
from ups.verify.backends.local import LocalBackend, LocalModel
from ups.verify.clarify import rewrite_instruction
from ups.verify.conversation import Usage
from ups.verify.scores import BayesianIntentScore, ScoreSettings

VARIANTS: dict[str, DraftSettings | None] = {
    "off": None,
    "match 2-3, 6 tokens": DraftSettings(longest_match=3, shortest_match=2, max_tokens=6),
    "match 2-3, 12 tokens": DraftSettings(longest_match=3, shortest_match=2, max_tokens=12),
    "match 3-4, 12 tokens": DraftSettings(longest_match=4, shortest_match=3, max_tokens=12),
    "match 1-3, 12 tokens": DraftSettings(longest_match=3, shortest_match=1, max_tokens=12),
}


REPLIES = ("intent hypotheses", "rewrite")
TOLERANCE = 1e-3
"""A probability further than this from the undrafted reply's counts as a different reply."""


def reply(
    kind: str, backend: LocalBackend, instruction: str, question: str, answer: str
) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """The chain's intents with their probabilities (from its hypothesis list and reply
    branches), or a rewrite (with no probabilities)."""
    if kind == "intent hypotheses":
        chain = BayesianIntentScore(backend, ScoreSettings(intent_reading="branches"))
        belief = chain.intents(instruction)[0]
        return belief.intents, belief.probs
    return (rewrite_instruction(backend, instruction, question, answer, usage=Usage()),), ()


def differs(
    value: tuple[tuple[str, ...], tuple[float, ...]],
    reference: tuple[tuple[str, ...], tuple[float, ...]],
) -> float:
    """How far a reply is from the undrafted one: infinite for other text, else the largest
    difference of a probability read from it."""
    if value[0] != reference[0]:
        return float("inf")
    return max((abs(a - b) for a, b in zip(value[1], reference[1], strict=True)), default=0.0)


class PassCounter:
    """Counts the decoder's forward passes (prefills, steps, multi-token extensions)."""

    def __init__(self, model: LocalModel) -> None:
        self.passes = 0
        for name in ("_prefill", "_step", "_extend"):
            inner = getattr(model, name)
            setattr(model, name, self._counting(inner))

    def _counting(self, inner: Callable[..., object]) -> Callable[..., object]:
        def counted(*args: object) -> object:
            self.passes += 1
            return inner(*args)

        return counted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--per-task", type=int, default=8)
    parser.add_argument("--seed", type=int, default=777)
    parser.add_argument("--out", type=Path, default=Path("runs/bench-drafting.json"))
    args = parser.parse_args()
    console = Console()
    backend = LocalBackend.open("ups-verifier")
    model = backend.local_model
    counter = PassCounter(model)
    rng = random.Random(args.seed)
    seconds: dict[tuple[str, str], list[float]] = defaultdict(list)
    passes: dict[tuple[str, str], list[int]] = defaultdict(list)
    differ: dict[tuple[str, str], int] = defaultdict(int)
    largest: dict[tuple[str, str], float] = defaultdict(float)
    for domain in tasks.verification_domains():
        intents = list(domain.phrasebook.intents.values())
        specs = generate(rng, [domain.phrasebook], args.per_task, p_ambiguous=0.5)
        for spec in track(specs, description=domain.task, transient=True):
            question = f"Do you mean: {intents[0]}, or {intents[1]}?"
            for kind in REPLIES:
                reference = None
                for variant, settings in VARIANTS.items():
                    model.drafting = settings
                    before_seconds, before_passes = model.model_seconds, counter.passes
                    value = reply(kind, backend, spec.text, question, intents[0])
                    seconds[kind, variant].append(model.model_seconds - before_seconds)
                    passes[kind, variant].append(counter.passes - before_passes)
                    if reference is None:
                        reference = value
                    else:
                        gap = differs(value, reference)
                        differ[kind, variant] += gap > TOLERANCE
                        largest[kind, variant] = max(largest[kind, variant], gap)
    table = Table(title=f"drafted greedy decoding, {args.per_task} instructions per task")
    for column in (
        "reply",
        "drafting",
        "model s (median)",
        "passes (mean)",
        "replies differing",
        "largest probability gap",
    ):
        table.add_column(column)
    rows = []
    for kind, variant in seconds:
        row = {
            "reply": kind,
            "drafting": variant,
            "seconds": statistics.median(seconds[kind, variant]),
            "passes": statistics.mean(passes[kind, variant]),
            "differing": differ[kind, variant],
            "largest_gap": largest[kind, variant],
            "replies": len(seconds[kind, variant]),
        }
        rows.append(row)
        table.add_row(
            kind,
            variant,
            f"{row['seconds']:.2f}",
            f"{row['passes']:.1f}",
            f"{row['differing']} of {row['replies']}",
            f"{row['largest_gap']:.1e}",
        )
    console.print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seed": args.seed, "rows": rows}, indent=2))
    console.print(f"written {args.out}")


if __name__ == "__main__":
    main()
