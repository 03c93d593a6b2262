"""``ups demo``: the main job of the README."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ups.bench.demo import DemoConfig, run_demo
from ups.cli.console import console


def demo(
    llm: Annotated[str, typer.Option(help="verifier backend spec")] = "local:smollm2",
    score: Annotated[
        str, typer.Option(help="score function (default: logits offline, bayesian_intent else)")
    ] = "",
    interactive: Annotated[
        bool, typer.Option(help="answer the robot's questions yourself at the terminal")
    ] = False,
    episodes: Annotated[
        Path | None,
        typer.Option(help="folder of calibration.jsonl / test.jsonl (default: shipped)"),
    ] = None,
    epsilon: Annotated[float, typer.Option(help="error budget (1 - coverage target)")] = 0.15,
    run_dir: Annotated[Path, typer.Option(help="where traces and the report go")] = Path(
        "runs/demo"
    ),
    cache: Annotated[Path | None, typer.Option(help="response cache")] = None,
) -> None:
    """Steer three simulated NutAssemblySquare executions with calibrated verification."""
    config = DemoConfig(
        llm=llm,
        score=score,
        epsilon=epsilon,
        interactive=interactive,
        episodes_dir=episodes,
        run_dir=run_dir,
        cache_path=cache,
    )
    try:
        run_demo(config, console)
    except (FileNotFoundError, RuntimeError, ValueError) as error:
        console.print(f"[bold red]demo stopped:[/bold red] {error}")
        raise typer.Exit(1) from error
