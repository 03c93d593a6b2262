"""``ups train-verifier``: regenerate the offline verifier's data and adapter from scratch."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from ups.bench.train_verifier import (
    VerifierTrainingConfig,
    check_adapter_source,
    export_adapter,
    train_verifier,
)
from ups.cli.console import console
from ups.config import with_overrides
from ups.options import config_options, fail


@config_options(VerifierTrainingConfig)
def train(
    run_dir: Annotated[Path, typer.Option(help="where the data, adapter and manifest go")] = Path(
        "runs/train-verifier"
    ),
    export: Annotated[
        Path | None,
        typer.Option(help="also copy the adapter and its manifest to this folder"),
    ] = None,
    adapter_from: Annotated[
        Path | None,
        typer.Option(
            help="take the adapter (and its manifest) from this folder, e.g. the shipped one, "
            "and fit only the item and intent heads to it"
        ),
    ] = None,
    progress: Annotated[bool, typer.Option(help="show progress")] = True,
    overrides: dict[str, Any] | None = None,
) -> None:
    """Generate the verification training data of every task and train the LoRA adapter of
    ``local:ups-verifier`` (resumes an interrupted run in the same --run-dir)."""
    config = with_overrides(VerifierTrainingConfig(), overrides or {})
    if run_dir.exists() and not run_dir.is_dir():
        fail("--run-dir", run_dir, "must be a folder (or not exist yet)")
    if adapter_from is not None:
        try:
            check_adapter_source(config, adapter_from)
        except ValueError as error:
            fail("--adapter-from", adapter_from, str(error))
    if export is not None and export.exists() and not export.is_dir():
        fail("--export", export, "must be a folder (or not exist yet)")
    import torch

    torch.set_num_threads(1)  # deterministic, and these machines are shared
    command = " ".join(["ups", *sys.argv[1:]])
    summary = train_verifier(
        config, run_dir, command=command, progress=progress, adapter_from=adapter_from
    )
    console.print(
        f"adapter {run_dir / summary['adapter_file']} (sha256 {summary['adapter_sha256']}, "
        f"{summary['adapter_bytes'] / 1e6:.2f} MB), {summary['steps']} steps, final loss "
        f"{summary['final_loss']:.4f}; item head sha256 {summary['item_head_sha256']}, "
        f"fitted on {summary['item_head_examples']} examples; intent head sha256 "
        f"{summary['intent_head_sha256']}, fitted on {summary['intent_head_examples']} "
        f"prompts (validation loss {summary['intent_head_validation_loss']:.4f}); data: "
        f"{summary['data']['examples']} examples from "
        f"{summary['data']['instructions']} instructions, max Jaccard similarity to an "
        f"evaluation instruction {summary['data']['max_jaccard_to_evaluation']:.3f}"
    )
    if export is not None:
        console.print(f"exported to {export_adapter(run_dir, export)}")
