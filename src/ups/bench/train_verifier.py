"""``ups train-verifier``: the offline verifier's adapter, from nothing, in one resumable run.

Generates the training data from every registered task's phrasebook and outcome table (the
paper's instruction tables held out by the guard), trains the LoRA adapter on the local base
model, and writes into one run directory: the data (JSONL), the adapter, the loss curve (JSONL
and a figure) and a manifest with the configuration, the data's statistics and the adapter's
sha256. ``--export`` copies the adapter and its manifest where ``local:ups-verifier`` loads
them from.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from statistics import fmean
from typing import Any, TypeVar

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ups import tasks
from ups.bench.figures import save_figure
from ups.records import append_record, read_records
from ups.runs import RunDir, file_sha256
from ups.verify.adaptation.dataset import (
    DataConfig,
    TrainingData,
    continued_pool,
    training_data,
)
from ups.verify.adaptation.examples import Example, ExampleMaker
from ups.verify.adaptation.grammar import GeneratedInstruction
from ups.verify.adaptation.guard import EvaluationGuard
from ups.verify.adaptation.trainer import AdapterConfig, train_adapter
from ups.verify.intent_head import (
    INTENT_HEAD_FILE,
    IntentFeatures,
    IntentHeadConfig,
    IntentHeadEnsemble,
    fit_intent_head,
)
from ups.verify.item_head import ITEM_HEAD_FILE, ITEM_ROLES, ItemHeadConfig, fit_item_head
from ups.verify.parsing import parse_probabilities
from ups.verify.paths import ADAPTER_FILE
from ups.verify.prompts import letters

MANIFEST = "manifest.json"
ADAPTER_MANIFEST = "manifest-adapter.json"
DATA_FILE = "data/examples.jsonl"
INSTRUCTIONS_FILE = "data/instructions.jsonl"
LOSS_FILE = "loss.jsonl"
FEATURES_DIR = "item_features"
INTENT_FEATURES_DIR = "intent_features"
FEATURE_CHUNK = 50
"""Examples per saved chunk of head features: an interrupted run redoes at most one chunk."""
HEAD_OUTPUTS = {
    ITEM_HEAD_FILE: "the item head read from the adapted model's hidden states",
    FEATURES_DIR: "the item features the head was fitted on, by chunk",
    INTENT_HEAD_FILE: "the intent head read from the adapted model's hidden states",
    INTENT_FEATURES_DIR: "the intent features the intent head was fitted on, by chunk",
}
"""The run's files of the head stages, as the run directory describes them."""
T = TypeVar("T")
IntentPrompt = tuple[Example, GeneratedInstruction, tuple[float, ...]]
"""An intent-probability prompt, the instruction it asks about, and its target distribution."""


@dataclass(frozen=True)
class VerifierTrainingConfig:
    data: DataConfig = field(default_factory=DataConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    item_head: ItemHeadConfig = field(default_factory=ItemHeadConfig)
    intent_head: IntentHeadConfig = field(default_factory=IntentHeadConfig)
    base: str = field(default="smollm2", metadata={"help": "local base model"})


def _write_data(run: RunDir, data: TrainingData) -> None:
    """The generated data, written once (a rerun regenerates identical data and keeps it)."""
    path = run.file(DATA_FILE)
    if path.exists():
        stored = [Example.from_dict(r) for r in read_records(path)]
        if stored != data.examples:
            raise RuntimeError(f"{path} holds other examples than this configuration generates")
        return
    instructions = run.file(INSTRUCTIONS_FILE)
    instructions.write_text(
        "".join(json.dumps(asdict(i), sort_keys=True) + "\n" for i in data.instructions)
    )
    path.write_text("".join(json.dumps(e.to_dict(), sort_keys=True) + "\n" for e in data.examples))


def data_summary(data: TrainingData) -> dict[str, Any]:
    return {
        "instructions": len(data.instructions),
        "examples": len(data.examples),
        "rejected_by_guard": data.rejected,
        "max_jaccard_to_evaluation": data.closest,
        "roles": dict(Counter(e.role.value for e in data.examples)),
        "families": dict(Counter(f"{i.task}/{i.family}" for i in data.instructions)),
    }


def plot_loss(losses: list[tuple[int, float]], path: Path) -> Path:
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 3.5))
    steps = [s for s, _ in losses]
    values = [v for _, v in losses]
    window = 10
    smooth = []
    for i in range(len(values)):
        recent = values[max(0, i - window) : i + 1]
        smooth.append(sum(recent) / len(recent))
    axis.plot(steps, values, alpha=0.3, label="per step")
    axis.plot(steps, smooth, label=f"mean of {window + 1} steps")
    axis.set_xlabel("optimiser step")
    axis.set_ylabel("reply cross-entropy (nats/token)")
    axis.legend()
    return save_figure(figure, path, title="verifier adapter training loss")


def train_verifier(
    config: VerifierTrainingConfig,
    run_dir: Path,
    *,
    command: str = "",
    progress: bool = True,
    adapter_from: Path | None = None,
) -> dict[str, Any]:
    """Generate, train (resuming an interrupted run), and describe the result.

    With ``adapter_from`` (a folder holding an adapter and its manifest, e.g. the shipped one)
    the adapter is taken from there, and only the item head is fitted to it."""
    from ups.verify.backends.weights import converted_dir, resolve_source

    run = RunDir.open(run_dir, kind="train-verifier", config=asdict(config))
    started = time.perf_counter()
    data = training_data(tasks.verification_domains(), tasks.evaluation_instructions(), config.data)
    _write_data(run, data)
    # before any training, so that a pool the grammar cannot give fails at once
    intents = intent_examples(data, config.intent_head, _intent_seed(config))
    generated = time.perf_counter() - started
    if adapter_from is not None:
        return _head_for_adapter(config, run, data, intents, adapter_from, command, progress)
    base = converted_dir(resolve_source(config.base))
    columns = (
        TextColumn("training the adapter"),
        BarColumn(),
        TextColumn("step {task.completed}/{task.total} loss {task.fields[loss]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=not progress) as bar:
        task = bar.add_task("train", total=None, loss="-")

        def on_step(step: int, total: int, loss: float) -> None:
            bar.update(task, completed=step, total=total, loss=f"{loss:.3f}")
            append_record(run.file(LOSS_FILE), {"step": step, "loss": loss})

        report = train_adapter(data.examples, config.adapter, base, run.path, on_step=on_step)
    head = _train_heads(config, run, data, intents, progress)
    losses = [(int(r["step"]), float(r["loss"])) for r in read_records(run.file(LOSS_FILE))]
    figure = plot_loss(losses, run.file("loss.png"))
    summary = {
        "command": command,
        "config": asdict(config),
        "base_model": config.base,
        "adapter_file": ADAPTER_FILE,
        "adapter_sha256": file_sha256(report.adapter),
        "adapter_bytes": report.adapter.stat().st_size,
        "data": data_summary(data),
        "steps": report.steps,
        "resumed_from_step": report.resumed_from,
        "final_loss": report.final_loss,
        "seconds_generating": generated,
        "seconds_training_this_run": report.seconds,
        "tokens_per_second": report.tokens_per_second,
        **head,
        "git_revision": run.manifest.get("git_revision"),
    }
    run.file(ADAPTER_MANIFEST).write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    for name, description in {
        DATA_FILE: "the generated training examples (prompt messages and target reply)",
        INSTRUCTIONS_FILE: "the generated instructions they were built from",
        ADAPTER_FILE: "the LoRA adapter (safetensors)",
        **HEAD_OUTPUTS,
        LOSS_FILE: "training loss per optimiser step",
        figure.name: "the loss curve",
        ADAPTER_MANIFEST: "what the adapter is and how it was made",
    }.items():
        run.record_output(name, description)
    return summary


def check_adapter_source(config: VerifierTrainingConfig, source: Path) -> dict[str, Any]:
    """The manifest of the adapter in ``source``, if it was trained on these settings' data
    and with this recipe (the head must see the data the adapter saw)."""
    manifest = source / MANIFEST
    if not (source / ADAPTER_FILE).is_file() or not manifest.is_file():
        raise ValueError(f"needs {ADAPTER_FILE} and {MANIFEST} in the folder")
    summary: dict[str, Any] = json.loads(manifest.read_text())
    recorded = summary.get("config", {})
    for part in ("data", "adapter"):
        if recorded.get(part) != json.loads(json.dumps(asdict(getattr(config, part)))):
            raise ValueError(
                f"the adapter was trained with other {part} settings than these; pass the "
                "settings its manifest records"
            )
    if file_sha256(source / ADAPTER_FILE) != summary.get("adapter_sha256"):
        raise ValueError(f"{ADAPTER_FILE} is not the adapter its {MANIFEST} describes")
    return summary


def _head_for_adapter(
    config: VerifierTrainingConfig,
    run: RunDir,
    data: TrainingData,
    intents: list[IntentPrompt],
    source: Path,
    command: str,
    progress: bool,
) -> dict[str, Any]:
    """Fit the item head to an existing adapter; its manifest gains the head's fields."""
    summary = check_adapter_source(config, source)
    adapter = run.file(ADAPTER_FILE)
    if not adapter.exists():
        shutil.copyfile(source / ADAPTER_FILE, adapter)
    if file_sha256(adapter) != summary.get("adapter_sha256"):
        raise ValueError(f"{adapter} is not the adapter its manifest in {source} describes")
    summary.update(_train_heads(config, run, data, intents, progress))
    summary["config"] = asdict(config)
    summary["item_head_command"] = summary["intent_head_command"] = command
    run.file(ADAPTER_MANIFEST).write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    for name, description in {
        ADAPTER_FILE: f"the LoRA adapter, copied from {source}",
        **HEAD_OUTPUTS,
        ADAPTER_MANIFEST: "what the adapter and the head are and how they were made",
    }.items():
        run.record_output(name, description)
    return summary


def _intent_seed(config: VerifierTrainingConfig) -> int:
    """The seed of the intent prompts and of the intent head's fit (the examples' is the
    data's seed + 1, :func:`~ups.verify.adaptation.dataset.build_examples`)."""
    return config.data.seed + 2


def _train_heads(
    config: VerifierTrainingConfig,
    run: RunDir,
    data: TrainingData,
    intents: list[IntentPrompt],
    progress: bool,
) -> dict[str, Any]:
    """Both heads, fitted to the run's adapter; their manifest fields."""
    items = train_item_head(config.item_head, run, data.examples, config.base, progress=progress)
    fitted = train_intent_head(
        config.intent_head,
        run,
        intents,
        len(data.instructions),
        config.base,
        seed=_intent_seed(config),
        progress=progress,
    )
    return {**items, **fitted}


def item_examples(examples: list[Example], n: int) -> list[tuple[Example, tuple[float, ...]]]:
    """The first ``n`` examples of the roles the item head reads, with their target
    distributions (the reply's probabilities)."""
    chosen = []
    for example in examples:
        if example.role not in ITEM_ROLES:
            continue
        n_items = sum(1 for line in example.answer.splitlines() if line[1:2] == ":")
        chosen.append((example, parse_probabilities(example.answer, letters(n_items))))
        if len(chosen) == n:
            break
    return chosen


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]


def _chunked_features(
    run: RunDir,
    folder: str,
    source: dict[str, Any],
    items: Sequence[T],
    describe: Callable[[T], Any],
    read: Callable[[T], dict[str, Any]],
    label: str,
    progress: bool,
) -> list[dict[str, Any]]:
    """``read(item)`` of every item (named arrays), in chunks saved as they come so that a
    rerun resumes. Chunks live under a digest of ``source`` (the adapter and block read from)
    and are named by their position and a digest of their items' ``describe``: other prompts
    never reuse a chunk, while a longer list that starts with the same prompts (more intent
    prompts from the same pool) reuses every chunk it shares."""
    import numpy as np

    digest = _digest(source)
    found: list[dict[str, Any]] = []
    columns = (
        TextColumn(label),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=not progress) as bar:
        task = bar.add_task("features", total=len(items))
        for start in range(0, len(items), FEATURE_CHUNK):
            chunk = items[start : start + FEATURE_CHUNK]
            name = f"{start // FEATURE_CHUNK:04d}-{_digest([describe(i) for i in chunk])}"
            path = run.file(f"{folder}/{digest}/{name}.npz")
            if path.exists():
                with np.load(path) as stored:
                    names = sorted({k.rstrip("0123456789") for k in stored.files})
                    found.extend({n: stored[f"{n}{i}"] for n in names} for i in range(len(chunk)))
            else:
                chunk_read = [read(item) for item in chunk]
                partial = path.with_suffix(".partial.npz")
                arrays = {f"{n}{i}": a for i, r in enumerate(chunk_read) for n, a in r.items()}
                np.savez(partial, **arrays)
                partial.replace(path)  # a chunk is whole or absent
                found.extend(chunk_read)
            bar.update(task, completed=min(start + FEATURE_CHUNK, len(items)))
    return found


def train_item_head(
    config: ItemHeadConfig,
    run: RunDir,
    examples: list[Example],
    base: str,
    *,
    progress: bool = True,
) -> dict[str, Any]:
    """Read the item features of the adapted model (the run's adapter merged into ``base``),
    then fit the head."""
    from ups.verify.backends.local import LocalModel

    adapter = run.file(ADAPTER_FILE)
    model = LocalModel.load(base, adapter=adapter)
    chosen = item_examples(examples, config.head_examples)
    source = {"adapter": file_sha256(adapter), "blocks": config.head_blocks}
    started = time.perf_counter()

    def read(item: tuple[Example, tuple[float, ...]]) -> dict[str, Any]:
        example, target = item
        labels = letters(len(target))
        return {"f": model.item_features(example.messages, labels, config.head_blocks)}

    read_all = _chunked_features(
        run,
        FEATURES_DIR,
        source,
        chosen,
        lambda item: item[0].to_dict(),
        read,
        "reading item features",
        progress,
    )
    head, loss = fit_item_head([r["f"] for r in read_all], [t for _, t in chosen], config)
    path = head.save(run.file(ITEM_HEAD_FILE))
    return {
        "item_head_file": ITEM_HEAD_FILE,
        "item_head_sha256": file_sha256(path),
        "item_head_examples": len(chosen),
        "item_head_roles": dict(Counter(e.role.value for e, _ in chosen)),
        "item_head_final_loss": loss,
        "seconds_item_head_this_run": time.perf_counter() - started,
    }


def intent_examples(data: TrainingData, config: IntentHeadConfig, seed: int) -> list[IntentPrompt]:
    """Intent-probability prompts (intents in random order) of the first
    ``config.intent_examples`` generated instructions, with their target distributions. Beyond
    the adapter's pool the same generator goes on, so the adapter's instructions come first
    and every further one passes the same evaluation guard."""
    import random

    rng = random.Random(seed)
    domains = tasks.verification_domains()
    makers = {d.task: ExampleMaker(d) for d in domains}
    pool = data.instructions
    if config.intent_examples > len(pool):
        pool = continued_pool(
            domains, tasks.evaluation_instructions(), data, config.intent_examples
        )
    chosen = []
    for spec in pool[: config.intent_examples]:
        example = makers[spec.task].intent_probabilities(rng, spec)
        n_items = sum(1 for line in example.answer.splitlines() if line[1:2] == ":")
        chosen.append((example, spec, parse_probabilities(example.answer, letters(n_items))))
    return chosen


def train_intent_head(
    config: IntentHeadConfig,
    run: RunDir,
    chosen: list[IntentPrompt],
    pool_size: int,
    base: str,
    *,
    seed: int,
    progress: bool = True,
) -> dict[str, Any]:
    """Read the intent features of the adapted model on the prompts :func:`intent_examples`
    chose (of the adapter's ``pool_size`` instructions and any beyond), then fit the head."""
    from ups.verify.backends.local import LocalModel

    adapter = run.file(ADAPTER_FILE)
    model = LocalModel.load(base, adapter=adapter)
    guard = EvaluationGuard(tasks.evaluation_instructions())
    source = {"adapter": file_sha256(adapter), "blocks": config.intent_blocks}
    started = time.perf_counter()

    def read(item: IntentPrompt) -> dict[str, Any]:
        example, spec, target = item
        labels = letters(len(target))
        found = model.intent_features(example.messages, spec.text, labels, config.intent_blocks)
        return {"instruction": found.instruction, "lines": found.lines}

    read_all = _chunked_features(
        run,
        INTENT_FEATURES_DIR,
        source,
        chosen,
        lambda item: item[0].to_dict(),
        read,
        "reading intent features",
        progress,
    )
    features = [IntentFeatures(r["instruction"], r["lines"]) for r in read_all]
    targets = [t for _, _, t in chosen]
    fits = [
        fit_intent_head(features, targets, config, seed=seed + index)
        for index in range(config.intent_fits)
    ]
    heads = [fit.head for fit in fits]
    reader = heads[0] if len(heads) == 1 else IntentHeadEnsemble(tuple(heads))
    path = reader.save(run.file(INTENT_HEAD_FILE))
    return {
        "intent_head_file": INTENT_HEAD_FILE,
        "intent_head_sha256": file_sha256(path),
        "intent_head_examples": len(chosen),
        "intent_head_fits": len(fits),
        "intent_head_instructions_beyond_the_pool": max(0, len(chosen) - pool_size),
        "intent_head_max_jaccard_to_evaluation": max(
            guard.similarity(s.text) for _, s, _ in chosen
        ),
        # one fit's figures, or the mean of several fits' (each fit's are in the list below)
        "intent_head_training_loss": fmean(fit.training_loss for fit in fits),
        "intent_head_validation_loss": fmean(fit.validation_loss for fit in fits),
        "intent_head_best_step": round(fmean(fit.best_step for fit in fits)),
        "intent_head_each_fit": [
            {
                "seed": seed + index,
                "training_loss": fit.training_loss,
                "validation_loss": fit.validation_loss,
                "best_step": fit.best_step,
            }
            for index, fit in enumerate(fits)
        ],
        "seconds_intent_head_this_run": time.perf_counter() - started,
    }


def export_adapter(run_dir: Path, target: Path) -> Path:
    """Copy the adapter, the heads and their manifest to ``target`` (e.g. the package's asset
    folder)."""
    target.mkdir(parents=True, exist_ok=True)
    for name in (ADAPTER_FILE, ITEM_HEAD_FILE, INTENT_HEAD_FILE):
        shutil.copyfile(run_dir / name, target / name)
    shutil.copyfile(run_dir / ADAPTER_MANIFEST, target / MANIFEST)
    return target / ADAPTER_FILE
