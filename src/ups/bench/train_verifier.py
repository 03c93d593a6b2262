"""``ups train-verifier``: the offline verifier's adapter, from nothing, in one resumable run.

Generates the training data from every registered task's phrasebook and outcome table (the
paper's instruction tables held out by the guard), trains the LoRA adapter on the local base
model, and writes into one run directory: the data (JSONL), the adapter, the loss curve (JSONL
and a figure) and a manifest with the configuration, the data's statistics and the adapter's
sha256. ``--export`` copies the adapter and its manifest where ``local:ups-verifier`` loads
them from.
"""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ups import tasks
from ups.bench.figures import save_figure
from ups.records import append_record, read_records
from ups.runs import RunDir, file_sha256
from ups.verify.adaptation.dataset import DataConfig, TrainingData, training_data
from ups.verify.adaptation.examples import Example
from ups.verify.adaptation.trainer import AdapterConfig, train_adapter
from ups.verify.paths import ADAPTER_FILE

MANIFEST = "manifest.json"
ADAPTER_MANIFEST = "manifest-adapter.json"
DATA_FILE = "data/examples.jsonl"
INSTRUCTIONS_FILE = "data/instructions.jsonl"
LOSS_FILE = "loss.jsonl"


@dataclass(frozen=True)
class VerifierTrainingConfig:
    data: DataConfig = field(default_factory=DataConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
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
) -> dict[str, Any]:
    """Generate, train (resuming an interrupted run), and describe the result."""
    from ups.verify.backends.weights import converted_dir, resolve_source

    run = RunDir.open(run_dir, kind="train-verifier", config=asdict(config))
    started = time.perf_counter()
    data = training_data(tasks.verification_domains(), tasks.evaluation_instructions(), config.data)
    _write_data(run, data)
    generated = time.perf_counter() - started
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
        "git_revision": run.manifest.get("git_revision"),
    }
    run.file(ADAPTER_MANIFEST).write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    for name, description in {
        DATA_FILE: "the generated training examples (prompt messages and target reply)",
        INSTRUCTIONS_FILE: "the generated instructions they were built from",
        ADAPTER_FILE: "the LoRA adapter (safetensors)",
        LOSS_FILE: "training loss per optimiser step",
        figure.name: "the loss curve",
        ADAPTER_MANIFEST: "what the adapter is and how it was made",
    }.items():
        run.record_output(name, description)
    return summary


def export_adapter(run_dir: Path, target: Path) -> Path:
    """Copy the adapter and its manifest to ``target`` (e.g. the package's asset folder)."""
    target.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / ADAPTER_FILE, target / ADAPTER_FILE)
    shutil.copyfile(run_dir / ADAPTER_MANIFEST, target / MANIFEST)
    return target / ADAPTER_FILE
