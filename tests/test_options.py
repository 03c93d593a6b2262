"""Options derived from configuration dataclasses, beside a command's own options."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.testing import CliRunner

from ups.options import config_options


@dataclass(frozen=True)
class Inner:
    k: int = field(default=3, metadata={"help": "samples per phase"})


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    epsilon: float = 0.15


app = typer.Typer()
received: dict[str, Any] = {}


@app.command()
@config_options(Outer)
def run(
    data: Annotated[Path, typer.Option(help="where the episodes are")],
    label: Annotated[str, typer.Option(help="a name for the run")] = "x",
    overrides: dict[str, Any] | None = None,
) -> None:
    received.update(data=data, label=label, overrides=overrides)


def test_the_commands_own_options_keep_their_help_and_stay_options() -> None:
    """The command's annotations are strings here (``from __future__ import annotations``);
    a required ``typer.Option`` must stay an option, not turn into a positional argument."""
    help_text = CliRunner().invoke(app, ["--help"]).output
    assert "--data" in help_text and "where the episodes are" in help_text
    assert "a name for the run" in help_text and "samples per phase" in help_text
    result = CliRunner().invoke(app, ["--data", "d.jsonl", "--k", "10"])
    assert result.exit_code == 0, result.output
    assert received == {"data": Path("d.jsonl"), "label": "x", "overrides": {"inner": {"k": 10}}}
    assert CliRunner().invoke(app, ["d.jsonl"]).exit_code == 2


@dataclass(frozen=True)
class Execution:
    workers: int = field(default=1, metadata={"help": "processes at once"})


both = typer.Typer()


@both.command()
@config_options(Outer)
@config_options(Execution, into="execution")
def run_both(
    overrides: dict[str, Any] | None = None, execution: dict[str, Any] | None = None
) -> None:
    received.update(overrides=overrides, execution=execution)


def test_two_dataclasses_give_one_command_their_options_separately() -> None:
    help_text = CliRunner().invoke(both, ["--help"]).output
    assert "processes at once" in help_text and "samples per phase" in help_text
    result = CliRunner().invoke(both, ["--workers", "3", "--k", "5"])
    assert result.exit_code == 0, result.output
    assert received["overrides"] == {"inner": {"k": 5}} and received["execution"] == {"workers": 3}
    CliRunner().invoke(both, [])
    assert received["overrides"] == {} and received["execution"] == {}


@dataclass(frozen=True)
class Readings:
    reading: str = field(default="head", metadata={"help": "how a reply is read"})


@dataclass(frozen=True)
class Verifier(Readings):
    llm: str = field(default="local:x", metadata={"help": "the verifier's backend"})


inherited = typer.Typer()


@inherited.command()
@config_options(Verifier)
def run_inherited(overrides: dict[str, Any] | None = None) -> None:
    received.update(overrides=overrides)


def test_a_class_lists_its_own_options_before_the_ones_it_inherits() -> None:
    """Dataclass inheritance puts the base's fields first; the help should not open the
    verifier's section with a reading before the backend it reads."""
    help_text = CliRunner().invoke(inherited, ["--help"]).output
    assert help_text.index("--llm") < help_text.index("--reading")
    result = CliRunner().invoke(inherited, ["--reading", "reply", "--llm", "local:y"])
    assert result.exit_code == 0, result.output
    assert received["overrides"] == {"reading": "reply", "llm": "local:y"}
