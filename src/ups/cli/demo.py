"""``ups demo``: the main job of the README."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.panel import Panel

from ups.bench.narration import NarrationConfig, run_narration_benchmark
from ups.bench.verifier_noise import VerifierNoiseModel
from ups.cli.bench import print_narration_result
from ups.cli.console import console
from ups.tasks.instructions import TASKS


def demo(
    run_dir: Annotated[Path, typer.Option(help="where results and figures go")] = Path("runs/demo"),
    epsilon: Annotated[float, typer.Option(help="error budget (1 - coverage target)")] = 0.15,
) -> None:
    """Run the narration-level benchmark of all three tasks end to end with the conformal engine."""
    console.print(
        Panel(
            "Narration-level benchmark of the paper's three tasks (nut_square, pnp_cup, "
            "insert_block): generate labelled episodes from the paper's instructions, score "
            "them, calibrate Simple Set / APS / CP on the calibration split, evaluate on the "
            "test split.\n[bold yellow]Verifier: the verifier NOISE MODEL[/bold yellow] "
            "(ups.bench.verifier_noise): it reads the true labels and corrupts them like an "
            "overconfident VLM would. It tests the calibration layer under known conditions; "
            "it is not a verifier.",
            title="ups demo",
        )
    )
    scorer = VerifierNoiseModel()
    for task in TASKS:
        config = NarrationConfig(task=task, epsilon=epsilon)
        result = run_narration_benchmark(config, scorer, run_dir / task)
        print_narration_result(result, scorer.name)
