"""Figures in the style of the paper: UQ bars (Fig. 5-7) and q-hat histograms (Appendix C)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ups.conformal.metrics import Metrics
from ups.steer.evaluation import SteeringSummary
from ups.types import Category

CATEGORIES = [c.value for c in Category]

# What a good method reaches in each category (the paper's dashed lines): coverage 1 - eps
# everywhere; ask only when the instruction is ambiguous; sets of 2 there, 1 otherwise.
CLARIFICATION_TARGET = {"straightforward": 0.0, "ambiguous": 1.0, "incapable": 0.0}
SET_SIZE_TARGET = {"straightforward": 1.0, "ambiguous": 2.0, "incapable": 1.0}


def save_figure(figure: Figure, path: Path, title: str = "") -> Path:
    """Title, lay out, write and release a figure (pyplot keeps every open figure alive)."""
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def grouped_bars(axis: Axes, groups: Sequence[str], series: Mapping[str, Sequence[float]]) -> None:
    """One bar per series in each group, side by side and labelled for the legend (the
    paper's UQ bars: a group per category, a bar per method)."""
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups))
    for s, (name, values) in enumerate(series.items()):
        axis.bar(x + (s - (len(series) - 1) / 2) * width, values, width, label=name)
    axis.set_xticks(x, groups)


def plot_uq_bars(
    metrics: Mapping[str, Mapping[str, Metrics]],
    epsilon: float,
    path: Path,
    *,
    title: str = "",
) -> Path:
    """Coverage, clarification rate and set size per category, one bar per method."""
    methods = list(metrics)
    panels = [
        ("Coverage", "coverage", {c: 1 - epsilon for c in CATEGORIES}),
        ("Clarification rate", "clarification_rate", CLARIFICATION_TARGET),
        ("Set size (largest per episode)", "episode_set_size", SET_SIZE_TARGET),
    ]
    figure, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for axis, (label, field, targets) in zip(axes, panels, strict=True):
        series = {
            method: [
                getattr(metrics[method][c], field) if c in metrics[method] else np.nan
                for c in CATEGORIES
            ]
            for method in methods
        }
        grouped_bars(axis, CATEGORIES, series)
        for c, category in enumerate(CATEGORIES):
            axis.hlines(targets[category], c - 0.45, c + 0.45, colors="k", linestyles="dashed")
        axis.set_title(label)
        if field != "episode_set_size":
            axis.set_ylim(0, 1.05)
    axes[0].legend(fontsize=8, loc="lower left")
    return save_figure(figure, path, title)


def plot_score_histograms(
    scores: Sequence[float],
    categories: Sequence[str],
    qhat: float,
    path: Path,
    *,
    title: str = "",
) -> Path:
    """Calibration non-conformity scores, overall and per category, with the q-hat line."""
    values = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(categories)
    groups = [("all", np.ones(values.size, dtype=bool))] + [
        (c, labels == c) for c in CATEGORIES if np.any(labels == c)
    ]
    figure, axes = plt.subplots(1, len(groups), figsize=(3.4 * len(groups), 3.0), sharex=True)
    bins = np.linspace(0.0, 1.0, 21)
    for axis, (name, chosen) in zip(np.atleast_1d(axes), groups, strict=True):
        axis.hist(values[chosen], bins=bins, color="tab:blue", alpha=0.8)
        if np.isfinite(qhat):
            axis.axvline(qhat, color="red", label=f"q-hat = {qhat:.3f}")
        axis.set_title(f"{name} (n={int(chosen.sum())})")
        axis.set_xlabel("non-conformity score")
    if np.isfinite(qhat):
        np.atleast_1d(axes)[0].legend(fontsize=8)
    else:
        figure.text(0.01, 0.01, "q-hat = inf: too few calibration episodes for 1 - eps", fontsize=8)
    return save_figure(figure, path, title)


VERDICT_COLOURS = {"tp": "tab:green", "tn": "tab:blue", "fp": "tab:red", "fn": "tab:orange"}


def plot_steering(
    summaries: Mapping[str, Mapping[str, SteeringSummary]], path: Path, *, title: str = ""
) -> Path:
    """Closed-loop verdicts per method (stacked TP / TN / FP / FN), one panel per category.

    The green part is the success rate (TP over all executions), as in the paper's Fig. 8.
    """
    methods = list(summaries)
    categories = list(dict.fromkeys(c for by in summaries.values() for c in by))
    figure, axes = plt.subplots(1, len(categories), figsize=(3.6 * len(categories), 3.4))
    for axis, category in zip(np.atleast_1d(axes), categories, strict=True):
        bottom = np.zeros(len(methods))
        for verdict, colour in VERDICT_COLOURS.items():
            values = np.array(
                [
                    getattr(summaries[m][category], verdict) if category in summaries[m] else 0.0
                    for m in methods
                ]
            )
            axis.bar(methods, values, bottom=bottom, color=colour, label=verdict.upper())
            bottom += values
        axis.set_ylim(0, 1.0)
        axis.set_title(category)
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="upper left")
    return save_figure(figure, path, title)


def plot_effort(effort: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """Human-effort rate of every collection method (the paper's Section V-B)."""
    figure, axis = plt.subplots(figsize=(4.2, 3.2))
    methods = list(effort)
    axis.bar(methods, [effort[m]["effort_rate"] for m in methods], color="#4c72b0")
    axis.set_ylabel("intervention steps / trajectory length")
    return save_figure(figure, path, "human effort during collection")


def plot_success(
    steering: Mapping[str, Mapping[str, Mapping[str, Any]]],
    path: Path,
    labels: Mapping[str, str],
) -> Path:
    """Success (TP) of every re-deployed method, one panel per condition and category."""
    panels = [(c, cat) for c in steering for cat in ("straightforward", "ambiguous")]
    figure, axes = plt.subplots(1, len(panels), figsize=(3.8 * len(panels), 3.6), squeeze=False)
    for axis, (condition, category) in zip(axes[0], panels, strict=True):
        deployments = [d for d, table in steering[condition].items() if table]  # those run
        values = [steering[condition][d].get(category, {}).get("tp", 0.0) for d in deployments]
        axis.bar(range(len(deployments)), values, color="#55a868")
        axis.set_xticks(range(len(deployments)), [labels[d] for d in deployments], rotation=60,
                        ha="right", fontsize=7)  # fmt: skip
        axis.set_ylim(0, 1)
        axis.set_title(f"{condition}, {category}", fontsize=9)
    axes[0][0].set_ylabel("success (TP)")
    return save_figure(figure, path, "re-deployment success")


def plot_reality(
    metrics: Mapping[str, Mapping[str, Mapping[str, float]]],
    epsilon: float,
    path: Path,
    *,
    title: str = "",
) -> Path:
    """Coverage against real outcomes, against imagined ones, and how often the robot asks,
    per category, one bar per predictor (:mod:`ups.bench.reality`)."""
    predictors = list(metrics)
    categories = [c for c in ("all", *CATEGORIES) if any(c in m for m in metrics.values())]
    panels = [
        ("Coverage against real outcomes", "coverage_real", 1 - epsilon),
        ("Coverage against imagined outcomes", "coverage_imagined", 1 - epsilon),
        ("Asks for help or clarification", "asks", None),
    ]
    figure, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for axis, (label, field, target) in zip(axes, panels, strict=True):
        series = {
            predictor: [metrics[predictor].get(c, {}).get(field, np.nan) for c in categories]
            for predictor in predictors
        }
        grouped_bars(axis, categories, series)
        if target is not None:
            axis.axhline(target, color="k", linestyle="dashed", linewidth=1)
        axis.set_title(label)
        axis.set_ylim(0, 1.05)
    axes[0].legend(fontsize=8, loc="lower left")
    return save_figure(figure, path, title)
