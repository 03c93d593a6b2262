"""The adapted verifier on a generated dev split: which options it can tell apart.

Queries of every task's deciding phase (the last one: place, insert), with the options the
training generator shows and their true sets by the annotator's rule, for three prompts: the
Bayesian chain's option-given-intent score (``BayesianIntentScore.conditional``: the intent
stated, no instruction), the vanilla score and the whole Bayesian chain (both on a generated
instruction), each read as ``--value-reading`` says. The generator's seed (``--seed``, default
777) is not the training data's (0), so no query is a training example (an instruction may
still repeat one: the grammar is finite), and no paper instruction is involved: this is the
split to choose a training recipe on. Per task, prompt and set of shown outcomes: how often
the option with the most mass is a true one, the mean mass on the least likely true option,
and the share of queries whose most likely option sits at the most frequent position
(near 1 with a low accuracy means a position bias rather than a reading of the options).

Run:  .venv/bin/python benchmarks/bench_verifier_dev.py [--per-task 24] [--adapter FILE]
      [--value-reading head|tokens|text]
"""

from __future__ import annotations

import argparse
import json
import random
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import track
from rich.table import Table

from ups import tasks
from ups.outcomes import true_option_set
from ups.types import Query
from ups.verify.adaptation.examples import Domain, option_query
from ups.verify.adaptation.grammar import SIDES, generate
from ups.verify.backends.base import Backend
from ups.verify.backends.decoder import DTYPES
from ups.verify.backends.local import ADAPTED_BASE, LocalBackend, LocalModel
from ups.verify.item_head import ITEM_HEAD_FILE
from ups.verify.paths import ADAPTER_FILE, shipped_adapter_dir
from ups.verify.scores import (
    DEFAULT_VALUE_READING,
    VALUE_READINGS,
    BayesianIntentScore,
    ScoreSettings,
    score_function,
)


@dataclass(frozen=True)
class Case:
    task: str
    prompt: str
    shown: tuple[str, ...]
    correct: bool
    least_true_mass: float
    argmax: int


def cases(
    backend: Backend, domain: Domain, per_task: int, rng: random.Random, settings: ScoreSettings
) -> list[Case]:
    deciding = domain.outcomes.phases[-1].phase
    vanilla = score_function("vanilla", backend, settings)
    chain = BayesianIntentScore(backend, settings)
    found = []
    for _ in track(range(per_task), description=domain.task, transient=True):
        side = rng.choice(SIDES)
        query = option_query(rng, domain, "-", phase=deciding)
        probs = chain.conditional(query, domain.phrasebook.intents[side]).probs
        found.append(_case(domain, "option given intent", query, [side], probs))
        (spec,) = generate(rng, [domain.phrasebook], 1, p_ambiguous=0.4)
        query = option_query(rng, domain, spec.text, phase=deciding)
        found.append(_case(domain, "vanilla", query, spec.intents, vanilla.score(query).probs))
        found.append(
            _case(domain, "bayesian_intent", query, spec.intents, chain.score(query).probs)
        )
    return found


def _case(
    domain: Domain,
    prompt: str,
    query: Query,
    intents: tuple[str, ...] | list[str],
    probs: tuple[float, ...],
) -> Case:
    true = true_option_set(query, domain.outcomes, intents)
    best = max(range(len(probs)), key=lambda i: probs[i])
    shown = tuple(sorted(str(o.outcome) for o in query.options if not o.is_none))
    return Case(domain.task, prompt, shown, best in true, min(probs[i] for i in true), best)


@dataclass(frozen=True)
class Row:
    task: str
    prompt: str
    shown: tuple[str, ...]
    n: int
    argmax_true: float
    least_true_mass: float
    top_position_share: float


def summary(found: list[Case]) -> list[Row]:
    groups: dict[tuple[str, str, tuple[str, ...]], list[Case]] = defaultdict(list)
    for case in found:
        groups[(case.task, case.prompt, case.shown)].append(case)
    rows = []
    for (task, prompt, shown), group in sorted(groups.items()):
        n = len(group)
        top = Counter(c.argmax for c in group).most_common(1)[0][1]
        rows.append(
            Row(
                task,
                prompt,
                shown,
                n,
                sum(c.correct for c in group) / n,
                sum(c.least_true_mass for c in group) / n,
                top / n,
            )
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-task", type=int, default=24, help="queries per task and prompt")
    parser.add_argument("--seed", type=int, default=777, help="the generator's seed (not 0)")
    parser.add_argument("--adapter", type=Path, help="a LoRA adapter (default: the shipped one)")
    parser.add_argument(
        "--dtype",
        choices=sorted(DTYPES),
        default="float32",
        help="the adapted model's projections (float32: as `local:ups-verifier` runs)",
    )
    parser.add_argument(
        "--value-reading",
        choices=VALUE_READINGS,
        default=DEFAULT_VALUE_READING,
        help="how the probabilities are read (head: the shipped item head, with the shipped "
        "adapter only)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench-verifier-dev.json"))
    args = parser.parse_args()
    if args.seed == 0:
        parser.error("--seed 0 is the training data's seed; choose another")
    if args.adapter is not None and not args.adapter.is_file():
        parser.error(f"--adapter {args.adapter}: no such file")
    adapter = args.adapter or shipped_adapter_dir() / ADAPTER_FILE
    head = shipped_adapter_dir() / ITEM_HEAD_FILE
    if args.value_reading == "head" and (args.adapter is not None or not head.is_file()):
        parser.error("--value-reading head needs the shipped adapter and its item head")
    model = LocalModel.load(
        ADAPTED_BASE,
        dtype=args.dtype,
        adapter=adapter,
        item_head=head if args.value_reading == "head" else None,
    )
    backend = LocalBackend(model)
    settings = ScoreSettings(value_reading=args.value_reading)
    rng = random.Random(args.seed)
    found = [
        c
        for d in tasks.verification_domains()
        for c in cases(backend, d, args.per_task, rng, settings)
    ]
    rows = summary(found)
    table = Table(title=f"{backend.model}, generated dev split (seed {args.seed}), deciding phase")
    for column in (
        "task",
        "prompt",
        "outcomes shown",
        "n",
        "argmax true",
        "least true mass",
        "top position share",
    ):
        table.add_column(column)
    for row in rows:
        table.add_row(
            row.task,
            row.prompt,
            ", ".join(row.shown),
            str(row.n),
            f"{row.argmax_true:.2f}",
            f"{row.least_true_mass:.2f}",
            f"{row.top_position_share:.2f}",
        )
    Console(width=160).print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "model": backend.model,
                "seed": args.seed,
                "value_reading": args.value_reading,
                "rows": [asdict(r) for r in rows],
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
