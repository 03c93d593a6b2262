"""``ups learn``: residual policy and gate from a user's own recorded interventions."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ups.cli.console import console
from ups.config import with_overrides
from ups.learn.training import LearnConfig
from ups.options import config_options, fail, setting_errors

app = typer.Typer(
    help="Learn a residual policy and its gate from recorded interventions.",
    no_args_is_help=True,
)


def _records_dir(option: str, path: Path) -> None:
    if not path.is_dir() or not any(path.rglob("*.npz")):
        fail(option, path, "must be a folder of intervention records (*.npz)")


@app.command()
@config_options(LearnConfig)
def train(
    interventions: Annotated[
        Path, typer.Option(help="folder of intervention records (*.npz), searched recursively")
    ],
    out: Annotated[Path, typer.Option(help="where the residual and the gate go")] = Path(
        "runs/learn"
    ),
    policy: Annotated[
        Path | None,
        typer.Option(help="the base policy's folder: its normalisers scale the inputs"),
    ] = None,
    progress: Annotated[bool, typer.Option(help="show progress")] = True,
    overrides: dict[str, Any] | None = None,
) -> None:
    """Train the residual policy (human - base action) and the gate (when the human takes
    over) on the records; an interrupted run resumes in the same --out."""
    with setting_errors():
        config = with_overrides(LearnConfig(), overrides or {})
    _records_dir("--interventions", interventions)
    if out.exists() and not out.is_dir():
        fail("--out", out, "must be a folder (or not exist yet)")
    if policy is not None and not (policy / "config.json").is_file():
        fail("--policy", policy, "must be a policy folder (config.json + model.safetensors)")
    import torch

    from ups.learn.data import load_records
    from ups.learn.training import GATE_DIR, RESIDUAL_DIR, learnable_data, train_corrections
    from ups.policies.diffusion import DiffusionPolicy

    records = load_records(interventions)
    try:
        learnable_data(records, config)
    except ValueError as error:
        fail("--interventions", interventions, str(error))
    torch.set_num_threads(1)  # deterministic, and these machines are shared
    base = DiffusionPolicy.load(policy) if policy is not None else None
    corrections = train_corrections(
        records,
        config,
        out,
        obs_normalizer=base.obs_normalizer if base else None,
        action_normalizer=base.action_normalizer if base else None,
        progress=progress,
    )
    table = Table(title=f"validation on held-out records ({out})")
    table.add_column("model")
    table.add_column("stopped at")
    table.add_column("metrics")
    for name in (RESIDUAL_DIR, GATE_DIR):
        manifest = corrections.manifests[name]
        table.add_row(
            name,
            f"{manifest['result']['best_step']} / {manifest['result']['steps']}",
            _metrics_text(manifest["validation_metrics"]),
        )
    console.print(table)


@app.command()
def evaluate(
    model: Annotated[Path, typer.Option(help="folder written by `ups learn train`")],
    interventions: Annotated[
        Path, typer.Option(help="held-out intervention records (*.npz) to evaluate on")
    ],
    json_out: Annotated[
        Path | None, typer.Option("--json", help="also write the metrics to this JSON file")
    ] = None,
) -> None:
    """How well the residual and the gate fit interventions they were not trained on: the
    residual's error against the zero correction, the gate's precision / recall / AUROC."""
    from ups.learn.training import GATE_DIR, corrections_problem, load_corrections

    _records_dir("--interventions", interventions)
    problem = corrections_problem(model)
    if problem is not None:
        fail("--model", model, problem)
    from ups.learn.data import CorrectionData, load_records
    from ups.learn.metrics import gate_metrics, residual_metrics

    corrections = load_corrections(model)
    data = CorrectionData.from_records(load_records(interventions))
    expected = corrections.residual.obs_normalizer.dim, corrections.residual.action_normalizer.dim
    if (data.obs_dim, data.action_dim) != expected:
        fail(
            "--interventions",
            interventions,
            f"holds {data.obs_dim}-D observations / {data.action_dim}-D actions, the model "
            f"takes {expected[0]} / {expected[1]}",
        )
    # judged on the steps it learned from: unmonitored ones too if it was (as every gate was
    # before the choice existed)
    unmonitored = bool(
        corrections.manifests[GATE_DIR]["learn_config"].get("gate_unmonitored", True)
    )
    metrics = {
        "residual": residual_metrics(corrections.residual, data),
        "gate": gate_metrics(corrections.gate, data.gate_steps(unmonitored)),
        "records": data.n_records,
        "trained_on": corrections.manifests["residual"]["data"]["sha256"],
        "evaluated_on": data.sha256(),
    }
    if metrics["trained_on"] == metrics["evaluated_on"]:
        console.print("[yellow]these are the training records: the figures are not held out")
    table = Table(title=f"{model} on {interventions} ({data.n_records} records)")
    table.add_column("model")
    table.add_column("metrics")
    table.add_row("residual", _metrics_text(metrics["residual"]))
    table.add_row("gate", _metrics_text(metrics["gate"]))
    console.print(table)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(metrics, indent=2) + "\n")


def _metrics_text(metrics: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.3g}" for k, v in metrics.items())
