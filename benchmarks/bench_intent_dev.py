"""The Bayesian chain's ``P(intent | instruction)`` on a generated dev split, read both ways.

For generated instructions of every task (the training generator with seed ``--seed``, default
777, not the training data's 0; no paper instruction is involved, so this is the split to
choose the intent reading on), the belief of ``BayesianIntentScore.intents`` with
``--intent-reading reply`` (the paper's prompt asking for a probability per hypothesised intent)
and ``branches`` (the model's own probabilities of its hypothesis lists), side by side on the
same instructions. Per task and category: for a straightforward instruction the mass on the
intended intent (1 is right) and how often it is above one half; for an ambiguous one the mass
on its least likely plausible intent (0.5 is right) and how often every plausible intent keeps
at least a quarter; and, for both, how often the belief all but rules out a true intent (mass
below 0.1): the tail that sets conformal prediction's q-hat, since an episode's score is one
minus its least likely true option. A second table splits the straightforward instructions by
the intent they name, so that a reading which favours one side shows as a gap between sides.
Intents are matched to the task's canonical intents up to case; a hypothesis that matches none
carries mass that counts for no side. Seconds per instruction are medians of single runs on a
shared machine: compare them within one run only.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_intent_dev.py [--per-task 30]
      [--out runs/bench-intent-dev.json]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import track
from rich.table import Table

from ups import tasks
from ups.verify.adaptation.examples import Domain
from ups.verify.adaptation.grammar import generate
from ups.verify.backends.base import Backend
from ups.verify.backends.spec import open_backend
from ups.verify.scores import INTENT_READINGS, BayesianIntentScore, ScoreSettings

RULED_OUT = 0.1
"""A true intent with less mass than this is all but ruled out."""


@dataclass(frozen=True)
class Belief:
    task: str
    instruction: str
    category: str
    reading: str
    intents: tuple[str, ...]
    """The task's intents the instruction leaves open (one: straightforward)."""
    true_mass: float
    """Straightforward: the intended intent's mass; ambiguous: the least plausible one's."""
    seconds: float


@dataclass(frozen=True)
class Row:
    task: str
    category: str
    reading: str
    n: int
    mean_true_mass: float
    right_share: float
    ruled_out_share: float
    median_seconds: float


def beliefs(
    backend: Backend,
    domain: Domain,
    per_task: int,
    rng: random.Random,
    readings: tuple[str, ...] = INTENT_READINGS,
) -> list[Belief]:
    """Each reading of the intent step on ``per_task`` generated instructions of one task."""
    canonical = {text.casefold(): side for side, text in domain.phrasebook.intents.items()}
    specs = generate(rng, [domain.phrasebook], per_task, p_ambiguous=0.5)
    found = []
    for reading in readings:
        chain = BayesianIntentScore(backend, ScoreSettings(intent_reading=reading))
        for spec in track(specs, description=f"{domain.task} {reading}", transient=True):
            start = time.perf_counter()
            belief, _ = chain.intents(spec.text)
            seconds = time.perf_counter() - start
            mass: dict[str, float] = defaultdict(float)
            for intent, p in zip(belief.intents, belief.probs, strict=True):
                side = canonical.get(intent.casefold())
                if side is not None:
                    mass[side] += p
            category = "ambiguous" if len(spec.intents) > 1 else "straightforward"
            true_mass = min(mass[side] for side in spec.intents)
            found.append(
                Belief(
                    domain.task,
                    spec.text,
                    category,
                    reading,
                    tuple(sorted(spec.intents)),
                    true_mass,
                    seconds,
                )
            )
    return found


def summary(found: list[Belief], *, by_intent: bool = False) -> list[Row]:
    """One row per task, category and reading; with ``by_intent``, one per task, reading and
    intended intent of the straightforward instructions (in the category column)."""
    groups: dict[tuple[str, str, str], list[Belief]] = defaultdict(list)
    for belief in found:
        if not by_intent:
            groups[(belief.task, belief.category, belief.reading)].append(belief)
        elif belief.category == "straightforward":
            groups[(belief.task, belief.intents[0], belief.reading)].append(belief)
    rows = []
    for (task, category, reading), group in sorted(groups.items()):
        bar = 0.25 if category == "ambiguous" else 0.5
        rows.append(
            Row(
                task,
                category,
                reading,
                len(group),
                statistics.fmean(b.true_mass for b in group),
                sum(b.true_mass > bar for b in group) / len(group),
                sum(b.true_mass < RULED_OUT for b in group) / len(group),
                statistics.median(b.seconds for b in group),
            )
        )
    return rows


def _table(title: str, group: str, rows: list[Row]) -> Table:
    table = Table(title=title)
    for column in (
        "task",
        group,
        "reading",
        "n",
        "true mass",
        "right share",
        f"ruled out (< {RULED_OUT})",
        "s / instr.",
    ):
        table.add_column(column)
    for row in rows:
        table.add_row(
            row.task,
            row.category,
            row.reading,
            str(row.n),
            f"{row.mean_true_mass:.2f}",
            f"{row.right_share:.2f}",
            f"{row.ruled_out_share:.2f}",
            f"{row.median_seconds:.2f}",
        )
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-task", type=int, default=30, help="instructions per task")
    parser.add_argument("--seed", type=int, default=777, help="the generator's seed (not 0)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-intent-dev.json"))
    parser.add_argument(
        "--readings", default=",".join(INTENT_READINGS), help="comma-separated intent readings"
    )
    args = parser.parse_args()
    readings = tuple(r for r in args.readings.split(",") if r)
    unknown = sorted(set(readings) - set(INTENT_READINGS))
    if unknown or not readings:
        parser.error(f"--readings: use some of {', '.join(INTENT_READINGS)}, not {unknown}")
    if args.seed == 0:
        parser.error("--seed 0 is the training data's seed; choose another")
    if args.per_task < 1:
        parser.error(f"--per-task must be >= 1, got {args.per_task}")
    backend = open_backend("local:ups-verifier")
    rng = random.Random(args.seed)
    found = [
        b
        for d in tasks.verification_domains()
        for b in beliefs(backend, d, args.per_task, rng, readings)
    ]
    rows = summary(found)
    per_intent = summary(found, by_intent=True)
    console = Console(width=140)
    title = f"{backend.model}: P(intent | instruction), generated dev split"
    console.print(_table(title, "category", rows))
    console.print(_table(f"{title}, straightforward, by intended intent", "intent", per_intent))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "model": backend.model,
                "seed": args.seed,
                "rows": [asdict(r) for r in rows],
                "rows_by_intent": [asdict(r) for r in per_intent],
                "beliefs": [asdict(b) for b in found],
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
