"""``ups bench audit``: the coverage audit over a grid of calibration sizes, budgets and rules.

Runs :func:`ups.conformal.coverage_audit` per cell, on exchangeable synthetic episodes or on a
pool of scored episodes (e.g. a narration run's JSONL), and writes a table, a JSON and a figure
of mean coverage against the theorem's band.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from rich.table import Table

from ups.bench.figures import save_figure
from ups.conformal.audit import CoverageAudit, coverage_audit
from ups.conformal.batch import EpisodeBatch
from ups.conformal.predictors import SequenceConformalPredictor
from ups.conformal.scores import Rule
from ups.conformal.synthetic import synthetic_batch
from ups.records import read_records
from ups.types import ScoredEpisode


@dataclass(frozen=True)
class AuditGrid:
    n_calibration: Sequence[int]
    epsilons: Sequence[float]
    rules: Sequence[Rule]
    n_splits: int = 1000
    n_test: int = 400
    seed: int = 0


def load_scored_pool(paths: Sequence[Path]) -> EpisodeBatch:
    episodes = [ScoredEpisode.from_dict(r) for path in paths for r in read_records(path)]
    if not episodes:
        raise ValueError(f"no scored episodes in {', '.join(map(str, paths))}")
    return EpisodeBatch.from_episodes(episodes)


def run_audit_grid(grid: AuditGrid, pool: EpisodeBatch | None = None) -> list[CoverageAudit]:
    """One audit per (n, epsilon, rule); synthetic data unless a pool is given."""
    audits = []
    for n in grid.n_calibration:
        for epsilon in grid.epsilons:
            for rule in grid.rules:
                rng = np.random.default_rng([grid.seed, n, round(epsilon * 1e6)])
                data = pool if pool is not None else synthetic_batch(n + grid.n_test, rng)
                n_test = min(grid.n_test, data.n_episodes - n)
                audits.append(
                    coverage_audit(
                        data,
                        partial(SequenceConformalPredictor, epsilon, rule),
                        n,
                        rng,
                        n_splits=grid.n_splits,
                        n_test=n_test,
                    )
                )
    return audits


def audit_table(audits: Sequence[CoverageAudit], title: str) -> Table:
    table = Table(title=title)
    for column in (
        "rule",
        "n",
        "eps",
        "mean cov.",
        "std",
        "5%-95%",
        "1-eps",
        "1-eps+1/(n+1)",
        "expected",
        "exp. std",
        "in bounds",
    ):
        table.add_column(column, justify="right")
    for a in audits:
        d = a.to_dict()
        table.add_row(
            a.rule,
            str(a.n_calibration),
            f"{a.epsilon:g}",
            f"{a.mean:.4f}",
            f"{a.std:.4f}",
            f"{d['q05']:.3f}-{d['q95']:.3f}",
            f"{a.lower_bound:.4f}",
            f"{a.upper_bound:.4f}",
            f"{a.expected_mean:.4f}",
            f"{a.expected_std:.4f}",
            "yes" if a.within_bounds() else "NO",
        )
    return table


def write_audit(audits: Sequence[CoverageAudit], directory: Path) -> tuple[Path, Path]:
    directory.mkdir(parents=True, exist_ok=True)
    json_path = directory / "audit.json"
    json_path.write_text(json.dumps([a.to_dict() for a in audits], indent=2) + "\n")
    figure, axis = plt.subplots(figsize=(max(6, 0.5 * len(audits)), 3.5))
    x = np.arange(len(audits))
    means = np.array([a.mean for a in audits])
    low = np.array([np.quantile(a.coverages, 0.05) for a in audits])
    high = np.array([np.quantile(a.coverages, 0.95) for a in audits])
    axis.errorbar(x, means, yerr=np.vstack([means - low, high - means]), fmt="o")
    for i, a in enumerate(audits):
        axis.hlines(a.lower_bound, i - 0.35, i + 0.35, colors="k", linestyles="dashed")
        axis.hlines(a.upper_bound, i - 0.35, i + 0.35, colors="r", linestyles="dashed")
    axis.set_xticks(
        x, [f"{a.rule}\nn={a.n_calibration}\ne={a.epsilon:g}" for a in audits], fontsize=6
    )
    axis.set_ylabel("test coverage")
    axis.set_title("coverage audit: black 1-eps, red 1-eps+1/(n+1)")
    return json_path, save_figure(figure, directory / "audit.png")
