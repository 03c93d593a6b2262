"""``ups task <name> ...``: each simulated task's own commands (demonstrations, training,
evaluation, fidelity), taken from the task registry."""

from __future__ import annotations

import typer

from ups import tasks

app = typer.Typer(help="Simulated tasks: data, training and evaluation.", no_args_is_help=True)

for _name in tasks.simulated_names():
    _task = tasks.get(_name)
    app.add_typer(_task.simulated().commands(), name=_name.replace("_", "-"), help=_task.title)
