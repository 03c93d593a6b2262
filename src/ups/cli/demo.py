"""``ups demo``: the main job of the README."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from ups.bench.demo import DemoConfig, run_demo
from ups.cli.console import console
from ups.config import with_overrides
from ups.options import config_options
from ups.verify.cache import check_cache


@config_options(DemoConfig)
def demo(
    cache: Annotated[Path | None, typer.Option(help="response cache")] = None,
    overrides: dict[str, Any] | None = None,
) -> None:
    """Steer three simulated executions with calibrated verification, and write a report."""
    config = with_overrides(DemoConfig(), overrides or {})
    check_cache(cache, "rw")
    try:
        run_demo(config, console, cache)
    except (FileNotFoundError, RuntimeError) as error:
        console.print(f"[bold red]demo stopped:[/bold red] {error}")
        raise typer.Exit(1) from error
