"""Metrics tables, for the terminal (rich) and for reports (markdown)."""

from __future__ import annotations

from collections.abc import Mapping

from rich.table import Table

from ups.conformal.metrics import Metrics
from ups.steer.evaluation import SteeringSummary

COLUMNS: tuple[tuple[str, str], ...] = (
    ("n", "n_episodes"),
    ("coverage", "coverage"),
    ("query cov.", "query_coverage"),
    ("clarify", "clarification_rate"),
    ("intervene", "intervention_rate"),
    ("empty", "empty_set_rate"),
    ("set size", "mean_set_size"),
    ("episode size", "episode_set_size"),
)


def _cell(metrics: Metrics, field: str) -> str:
    value = getattr(metrics, field)
    return str(value) if isinstance(value, int) else f"{value:.3f}"


def _rows(table: Mapping[str, Mapping[str, Metrics]]) -> list[list[str]]:
    return [
        [method, category, *(_cell(metrics, field) for _, field in COLUMNS)]
        for method, by_category in table.items()
        for category, metrics in by_category.items()
    ]


def metrics_rich_table(table: Mapping[str, Mapping[str, Metrics]], title: str) -> Table:
    rich_table = Table(title=title, show_lines=False)
    rich_table.add_column("method")
    rich_table.add_column("category")
    for header, _ in COLUMNS:
        rich_table.add_column(header, justify="right")
    previous = None
    for row in _rows(table):
        if previous is not None and row[0] != previous:
            rich_table.add_section()
        previous = row[0]
        rich_table.add_row(*row)
    return rich_table


def metrics_markdown(table: Mapping[str, Mapping[str, Metrics]]) -> str:
    header = ["method", "category", *(h for h, _ in COLUMNS)]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in _rows(table)]
    return "\n".join(lines) + "\n"


def steering_markdown(summaries: Mapping[str, Mapping[str, SteeringSummary]]) -> str:
    """The paper's Table: TP / TN / FP / FN, success, questions and human effort per method."""
    header = [
        "method",
        "category",
        "n",
        "TP",
        "TN",
        "FP",
        "FN",
        "success",
        "questions",
        "human effort",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for method, by_category in summaries.items():
        for category, s in by_category.items():
            cells = (
                [method, category, str(s.n)]
                + [f"{v:.2f}" for v in (s.tp, s.tn, s.fp, s.fn, s.success_rate)]
                + [f"{s.questions_per_execution:.2f}", f"{s.human_effort:.3f}"]
            )
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
