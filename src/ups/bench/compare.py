"""Side by side: narration benchmark runs of several verifiers and score functions.

The paper's Fig. 5 compares score functions by what each UQ method does with them, per
category. Each ``ups bench narration`` run answers that for one (verifier, score, task); this
module reads the ``results.json`` of many runs and lays them out together, so that a base
model and its adapted version, or two score functions, can be read in one table and one figure.
Nothing is recomputed: the rows are the runs' own numbers.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch

from ups.bench.figures import CATEGORIES, save_figure
from ups.runs import MANIFEST
from ups.verify.scores import READ_SCORES

RESULTS_FILE = "results.json"
METHODS = ("Simple Set", "APS", "CP", "Forewarn")
_VERIFIER = re.compile(r"^(?P<score>\S+) \((?P<backend>.+)\)$")


class ComparisonError(ValueError):
    """A results file that is not a narration benchmark's."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


@dataclass(frozen=True)
class NarrationRun:
    """One narration benchmark run, as its ``results.json`` reports it."""

    task: str
    backend: str
    score: str
    informativeness: float
    unscorable: int
    episodes: int
    """Episodes the run tried to score, the unscorable ones included."""
    qhat: float
    metrics: dict[str, dict[str, dict[str, Any]]]
    """method -> category (and ``overall``) -> metric name -> value."""
    reading: str | None = None
    """How the verifier's probabilities were read (``head``, ``tokens``, ``text``), as the run's
    manifest records it; None for a score that reads none (letter logits) or a run that
    recorded none (before readings were options)."""

    @property
    def verifier(self) -> str:
        name = f"{self.backend} {self.score}"
        return name if self.reading is None else f"{name} [{self.reading}]"

    def value(self, method: str, category: str, metric: str) -> float | None:
        """A metric of one method in one category; None where the run had no such episode
        (e.g. every incapable test episode was unscorable) or was written before the metric
        existed."""
        value = self.metrics.get(method, {}).get(category, {}).get(metric)
        return None if value is None else float(value)

    @classmethod
    def from_results(cls, path: Path) -> NarrationRun:
        data = json.loads(path.read_text())
        try:
            match = _VERIFIER.match(data["verifier"])
            if match is None:
                raise ComparisonError(path, f"verifier {data['verifier']!r} names no backend")
            composition = data["composition"]
            return cls(
                task=str(data["config"]["task"]),
                backend=match["backend"],
                score=match["score"],
                informativeness=float(data["informativeness"]["true_mass_over_uniform"]),
                unscorable=sum(int(composition[s]["unscorable"]) for s in composition),
                episodes=sum(
                    int(composition[s]["n"]) + int(composition[s]["unscorable"])
                    for s in composition
                ),
                qhat=float(data["qhat"]["CP"]),
                metrics=data["metrics"],
                reading=_recorded_reading(path.parent / MANIFEST)
                if match["score"] in READ_SCORES
                else None,
            )
        except KeyError as missing:
            raise ComparisonError(
                path, f"not a narration benchmark result (no {missing})"
            ) from None


def _recorded_reading(manifest: Path) -> str | None:
    if not manifest.is_file():
        return None
    verifier = json.loads(manifest.read_text()).get("config", {}).get("verifier", {})
    if not isinstance(verifier, dict) or verifier.get("value_reading") is None:
        return None
    intents = verifier.get("intent_reading")
    reading = str(verifier["value_reading"])
    return reading if intents is None else f"{reading}, {intents} intents"


def find_runs(roots: Iterable[Path]) -> list[NarrationRun]:
    """Every narration result under the given directories, ordered by task, backend, score."""
    runs = [NarrationRun.from_results(p) for root in roots for p in root.rglob(RESULTS_FILE)]
    return sorted(runs, key=lambda r: (r.task, r.backend, r.score, r.reading or ""))


def format_value(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def comparison_markdown(runs: Sequence[NarrationRun]) -> str:
    """One table per task: a row per (verifier, method); coverage, clarification rate and set
    size (the largest set of each episode, the paper's target) per category, with the verifier's
    informativeness, unscorable episodes and CP's q-hat beside them."""
    per_category = " | ".join(
        f"{name} {c[:5]}." for name in ("cov.", "clarify", "size") for c in CATEGORIES
    )
    header = f"| verifier | inform. | unscorable | q-hat CP | method | {per_category} |"
    rule = "|" + "---|" * (5 + 3 * len(CATEGORIES))
    sections = []
    for task in sorted({r.task for r in runs}):
        lines = [f"### {task}", "", header, rule]
        for run in (r for r in runs if r.task == task):
            for method in METHODS:
                cells = [
                    format_value(run.value(method, category, metric))
                    for metric in ("coverage", "clarification_rate", "episode_set_size")
                    for category in CATEGORIES
                ]
                lines.append(
                    f"| {run.verifier} | {run.informativeness:+.3f} | "
                    f"{run.unscorable}/{run.episodes} | {run.qhat:.3f} | {method} | "
                    + " | ".join(cells)
                    + " |"
                )
        sections.append("\n".join(lines))
    return "\n\n".join(sections) + "\n"


def plot_comparison(runs: Sequence[NarrationRun], method: str, path: Path) -> Path:
    """Per task, the chosen method's coverage, clarification rate and set size per category,
    one bar per verifier (the layout of the paper's Fig. 5)."""
    task_names = sorted({r.task for r in runs})
    metrics = (
        ("coverage", "coverage"),
        ("clarification_rate", "clarify"),
        ("episode_set_size", "set size"),
    )
    figure, axes = plt.subplots(
        len(task_names),
        len(metrics),
        figsize=(4.2 * len(metrics), 2.8 * len(task_names)),
        squeeze=False,
    )
    positions = np.arange(len(CATEGORIES))
    verifiers = sorted({r.verifier for r in runs})
    width = 0.8 / len(verifiers)
    colours = plt.get_cmap("tab20")
    for row, task in enumerate(task_names):
        for column, (metric, label) in enumerate(metrics):
            axis = axes[row][column]
            for run in (r for r in runs if r.task == task):
                number = verifiers.index(run.verifier)
                values = [run.value(method, c, metric) or 0.0 for c in CATEGORIES]
                axis.bar(
                    positions + number * width,
                    values,
                    width,
                    color=colours(number % 20),
                )
            axis.set_xticks(positions + 0.4 - width / 2, CATEGORIES)
            axis.set_title(f"{task}: {label}")
    handles = [Patch(color=colours(n % 20)) for n in range(len(verifiers))]
    axes[0][-1].legend(handles, verifiers, fontsize=7)
    return save_figure(figure, path, f"{method} per verifier and score function")


def write_comparison(runs: Sequence[NarrationRun], directory: Path) -> list[Path]:
    """``comparison.md``, ``comparison.json`` and ``comparison_cp.png`` in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    markdown = directory / "comparison.md"
    markdown.write_text(comparison_markdown(runs))
    table = directory / "comparison.json"
    rows = [
        {
            "task": r.task,
            "backend": r.backend,
            "score": r.score,
            "informativeness": r.informativeness,
            "unscorable": r.unscorable,
            "episodes": r.episodes,
            "qhat_cp": r.qhat,
            "metrics": r.metrics,
        }
        for r in runs
    ]
    table.write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n")
    return [markdown, table, plot_comparison(runs, "CP", directory / "comparison_cp.png")]
