"""Entry point of the ``ups`` command; each command group lives in its own module."""

from __future__ import annotations

import typer

from ups.cli import (
    bench,
    cache,
    demo,
    learn,
    llm_server,
    reproduce,
    task,
    train_verifier,
    verify,
)

app = typer.Typer(
    name="ups",
    help="Uncertainty-aware policy steering: calibrated verification of robot policy samples.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)
app.add_typer(verify.app, name="verify")
app.add_typer(llm_server.app, name="serve-llm")
app.add_typer(cache.app, name="cache")
app.add_typer(bench.app, name="bench")
app.add_typer(task.app, name="task")
app.add_typer(reproduce.app, name="reproduce")
app.add_typer(learn.app, name="learn")
app.command("demo")(demo.demo)
app.command("train-verifier")(train_verifier.train)


if __name__ == "__main__":
    app()
