"""A live terminal view of steering executions (what ``ups demo`` shows as it runs)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from ups.steer.steerer import EventKind, PhaseProposal, SteeringEvent
from ups.steer.trace import ClarificationRound
from ups.types import Decision, DecisionKind, PredictionSet, Query

DECISION_STYLE = {
    DecisionKind.EXECUTE: "bold green",
    DecisionKind.CLARIFY: "bold yellow",
    DecisionKind.INTERVENE: "bold red",
}


def options_table(
    query: Query, probs: tuple[float, ...], prediction: PredictionSet | None, title: str
) -> Table:
    table = Table(title=title, title_justify="left")
    table.add_column("option")
    table.add_column("narrated outcome")
    table.add_column("samples", justify="right")
    table.add_column("p", justify="right")
    table.add_column("in set", justify="center")
    for option in query.options:
        p = f"{probs[option.index]:.3f}" if probs else "-"
        member = prediction is not None and option.index in prediction.members
        table.add_row(
            option.letter,
            option.text,
            str(len(option.samples)) if not option.is_none else "",
            p,
            "[bold]yes[/bold]" if member else "",
        )
    return table


def describe(decision: Decision, query: Query) -> str:
    if decision.kind is DecisionKind.EXECUTE:
        assert decision.option is not None
        return f"execute {query.options[decision.option].letter}"
    if decision.kind is DecisionKind.CLARIFY:
        letters = ", ".join(query.options[i].letter for i in sorted(decision.candidates))
        return f"clarify among {letters}"
    return "ask for an intervention" + (" (empty set)" if decision.empty else "")


class LiveSteeringView:
    """A :class:`~ups.steer.steerer.Steerer` observer that prints each step."""

    def __init__(self, console: Console) -> None:
        self.console = console
        self._proposal: PhaseProposal | None = None

    def __call__(self, event: SteeringEvent) -> None:
        data = event.data
        if event.kind is EventKind.PROPOSAL:
            self._proposal = data["proposal"]
            self.console.rule(f"phase: {event.phase}")
        elif event.kind is EventKind.SCORES:
            query = data["query"]
            title = f"instruction: {query.instruction!r}"
            self.console.print(options_table(query, data["probs"], data["prediction"], title))
            if data["error"]:
                self.console.print(f"[red]verifier gave no scores:[/red] {data['error']}")
        elif event.kind is EventKind.QUESTION:
            round_: ClarificationRound = data["round"]
            kind = "multiple choice" if round_.structured else "question"
            self.console.print(f"[yellow]robot ({kind}):[/yellow] {round_.question}")
            self.console.print(f"[cyan]user:[/cyan] {round_.answer}")
            if not round_.structured:
                self.console.print(f"rewritten instruction: {round_.instruction!r}")
        elif event.kind is EventKind.DECISION:
            decision: Decision = data["decision"]
            text = describe(decision, data["query"])
            self.console.print(f"decision: [{DECISION_STYLE[decision.kind]}]{text}[/]")
        elif event.kind is EventKind.OUTCOME:
            sample, human = data["executed_sample"], data["human_steps"]
            who = f"sample {sample}" if sample is not None else "the teleoperator"
            if sample is not None and human:
                who += f", {human} steps corrected by the person supervising it"
            self.console.print(f"real outcome ({who}): [bold]{data['outcome'].text}[/bold]")
