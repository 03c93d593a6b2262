"""``ups reproduce sim``: every step of the simulated experiment, resumable."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markdown import Markdown

from ups.cli.console import console
from ups.options import fail

app = typer.Typer(help="Reproduce the paper's experiments from scratch.", no_args_is_help=True)


@app.command()
def sim(
    quick: Annotated[
        bool, typer.Option(help="every step on a toy scale (minutes, not hours)")
    ] = False,
    root: Annotated[
        Path | None,
        typer.Option(help="output folder (default runs/reproduce-sim, or ...-quick)"),
    ] = None,
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
) -> None:
    """Demos, policy, rollouts, world model, calibration, evaluation and report.

    Rerun the same command after an interruption: finished steps are skipped and the
    interrupted one resumes from its records.
    """
    from ups.bench.reproduce import ReproduceConfig, Reproduction

    config = ReproduceConfig.quick() if quick else ReproduceConfig()
    folder = root or Path("runs") / ("reproduce-sim-quick" if quick else "reproduce-sim")
    if folder.exists() and not folder.is_dir():
        fail("--root", folder, "must be a folder (or not exist yet)")
    report = Reproduction(config, folder, console, progress=progress).run_all()
    console.print(Markdown(report.read_text()))
    console.print(f"everything is in [bold]{folder}[/bold]")
