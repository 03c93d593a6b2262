"""Can a training recipe teach the adapter to tell the deciding phase's outcomes apart?

With left, right and the failure all shown, the shipped adapter's option-given-intent score is
hardly better than chance (1/3) at putting its mass on the intended side. This probe trains an
adapter with the project's trainer (:func:`~ups.verify.adaptation.trainer.train_adapter`) on
that hard case only (option-given-intent examples of the deciding phase with every outcome
shown, generated with seed 0 for ``--train-tasks``), then reads every distinct such prompt of
every task (each order of the outcomes x both intents: 12 per task) as the score function reads
it (:meth:`~ups.verify.scores.BayesianIntentScore.conditional`, greedy reply, token reading),
for the probe and for the shipped adapter. Those prompts are few and the training examples are
drawn from them, so on a training task the figure is the fit; a task left out of
``--train-tasks`` shows whether what was learnt carries over. No paper instruction is involved.

Run:  .venv/bin/python benchmarks/bench_adapter_probe.py [--top-layers 4] [--value-weight 5]
      (resumable: the trainer's checkpoints are in --run-dir)
"""

from __future__ import annotations

import argparse
import itertools
import json
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import Progress, TextColumn, track
from rich.table import Table

from ups import tasks
from ups.outcomes import true_option_set
from ups.types import Query
from ups.verify.adaptation.examples import Domain, Example, ExampleMaker
from ups.verify.adaptation.grammar import SIDES
from ups.verify.adaptation.trainer import AdapterConfig, train_adapter
from ups.verify.backends.decoder import DTYPES
from ups.verify.backends.local import ADAPTED_BASE, LocalBackend, LocalModel
from ups.verify.backends.weights import converted_dir, resolve_source
from ups.verify.paths import ADAPTER_FILE, shipped_adapter_dir
from ups.verify.scores import BayesianIntentScore


@dataclass(frozen=True)
class Fit:
    adapter: str
    task: str
    trained_on: bool
    prompts: int
    argmax_true: float
    least_true_mass: float
    positions: list[int]
    """The distinct positions the most likely option took."""


def hard_examples(domains: list[Domain], n: int) -> list[Example]:
    """``n`` option-given-intent examples of the deciding phase with every outcome shown."""
    rng = random.Random(0)
    makers = [ExampleMaker(d) for d in domains]
    found: list[Example] = []
    while len(found) < n:
        maker = makers[rng.randrange(len(makers))]
        last = maker.domain.outcomes.phases[-1]
        example = maker.option_score(rng, last.phase)
        if all(o.text in example.messages[-1].content for o in last.outcomes):
            found.append(example)
    return found


def every_prompt(domain: Domain) -> list[tuple[Query, str, frozenset[int]]]:
    """Each order of the deciding phase's outcomes, with each intent and its true set."""
    last = domain.outcomes.phases[-1]
    found = []
    for order in itertools.permutations(last.outcomes):
        query = last.query("-", order)
        for side in SIDES:
            true = true_option_set(query, domain.outcomes, [side])
            found.append((query, domain.phrasebook.intents[side], true))
    return found


def measure(
    label: str, adapter: Path, dtype: str, domains: list[Domain], trained: set[str]
) -> list[Fit]:
    chain = BayesianIntentScore(
        LocalBackend(LocalModel.load(ADAPTED_BASE, dtype=dtype, adapter=adapter))
    )
    fits = []
    for domain in domains:
        correct, least, positions = 0, 0.0, set()
        prompts = every_prompt(domain)
        for query, intent, true in track(prompts, description=f"{label} {domain.task}"):
            probs = chain.conditional(query, intent).probs
            best = max(range(len(probs)), key=lambda i: probs[i])
            correct += best in true
            least += min(probs[i] for i in true)
            positions.add(best)
        n = len(prompts)
        fits.append(
            Fit(
                label,
                domain.task,
                domain.task in trained,
                n,
                correct / n,
                least / n,
                sorted(positions),
            )
        )
    return fits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-tasks", default="nut_square,pnp_cup")
    parser.add_argument("--examples", type=int, default=240)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--top-layers", type=int, default=4)
    parser.add_argument("--value-weight", type=float, default=5.0)
    parser.add_argument("--learning-rate", type=float, default=3e-3)
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="float32")
    parser.add_argument("--run-dir", type=Path, help="default: runs/adapter-probe/<settings>")
    args = parser.parse_args()
    domains = tasks.verification_domains()
    names = {d.task for d in domains}
    trained = set(args.train_tasks.split(","))
    if not trained <= names:
        parser.error(f"--train-tasks: unknown {sorted(trained - names)}; use {sorted(names)}")
    config = AdapterConfig(
        top_layers=args.top_layers,
        epochs=args.epochs,
        learning_rate=args.learning_rate,
        dtype=args.dtype,
        value_weight=args.value_weight,
        checkpoint_every=10,
    )
    run_dir = args.run_dir or Path(
        f"runs/adapter-probe/top{args.top_layers}-w{args.value_weight:g}-n{args.examples}"
        f"-e{args.epochs}-{'+'.join(sorted(trained))}"
    )
    examples = hard_examples([d for d in domains if d.task in trained], args.examples)
    started = time.perf_counter()
    console = Console(width=140)
    console.print(f"training {len(examples)} examples into {run_dir}")
    base = converted_dir(resolve_source(ADAPTED_BASE))
    with Progress(*Progress.get_default_columns(), TextColumn("loss {task.fields[loss]}")) as bar:
        task = bar.add_task("training", total=None, loss="-")

        def on_step(step: int, total: int, loss: float) -> None:
            bar.update(task, completed=step, total=total, loss=f"{loss:.3f}")

        report = train_adapter(examples, config, base, run_dir, on_step=on_step)
    console.print(
        f"{report.steps} steps (resumed at {report.resumed_from}), final loss "
        f"{report.final_loss:.4f}, {time.perf_counter() - started:.0f} s"
    )
    fits = measure("probe", run_dir / ADAPTER_FILE, args.dtype, domains, trained)
    # the shipped adapter was trained on every task's examples
    fits += measure("shipped", shipped_adapter_dir() / ADAPTER_FILE, args.dtype, domains, names)
    table = Table(title="option given intent, deciding phase, every outcome shown")
    for column in (
        "adapter",
        "task",
        "trained on",
        "prompts",
        "argmax true",
        "least true mass",
        "positions",
    ):
        table.add_column(column)
    for fit in fits:
        table.add_row(
            fit.adapter,
            fit.task,
            "yes" if fit.trained_on else "no",
            str(fit.prompts),
            f"{fit.argmax_true:.2f}",
            f"{fit.least_true_mass:.2f}",
            ",".join(map(str, fit.positions)),
        )
    console.print(table)
    out = run_dir / "fit.json"
    summary = {
        "config": asdict(config),
        "examples": len(examples),
        "train_tasks": sorted(trained),
        "final_loss": report.final_loss,
        "fits": [asdict(f) for f in fits],
    }
    out.write_text(json.dumps(summary, indent=2) + "\n")
    console.print(f"wrote {out}")


if __name__ == "__main__":
    main()
