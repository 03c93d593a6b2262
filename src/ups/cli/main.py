"""Entry point of the ``ups`` command; each command group lives in its own module."""

from __future__ import annotations

import typer

from ups.cli import task

app = typer.Typer(
    name="ups",
    help="Uncertainty-aware policy steering: calibrated verification of robot policy samples.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)


app.add_typer(task.app, name="task")


@app.callback()
def _root() -> None:
    """Uncertainty-aware policy steering (UPS)."""


if __name__ == "__main__":
    app()
