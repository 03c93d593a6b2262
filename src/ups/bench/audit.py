"""``ups bench audit``: the coverage audit over a grid of calibration sizes, budgets and rules.

Runs :func:`ups.conformal.coverage_audit` per cell, on exchangeable synthetic episodes or on a
pool of scored episodes (e.g. a narration run's JSONL), and writes a table, a JSON and a figure
of mean coverage against the theorem's band.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from rich.table import Table

from ups.bench.figures import save_figure
from ups.config import SettingError, all_of, at_least, open_unit
from ups.conformal.audit import CoverageAudit, coverage_audit
from ups.conformal.batch import EpisodeBatch
from ups.conformal.predictors import SequenceConformalPredictor
from ups.conformal.scores import RULES, Rule, check_rule
from ups.conformal.synthetic import synthetic_batch
from ups.records import read_records
from ups.types import ScoredEpisode


@dataclass(frozen=True)
class AuditGrid:
    """The cells of a coverage audit: every (calibration size, error budget, rule)."""

    n: tuple[int, ...] = field(
        default=(20, 80, 300), metadata={"help": "calibration sizes, comma-separated"}
    )
    epsilon: tuple[float, ...] = field(
        default=(0.05, 0.15, 0.3), metadata={"help": "error budgets, comma-separated"}
    )
    rule: tuple[str, ...] = field(
        default=RULES, metadata={"help": "coverage rules, comma-separated"}
    )
    splits: int = field(default=1000, metadata={"help": "random calibration/test splits per cell"})
    n_test: int = field(default=400, metadata={"help": "test episodes per split"})
    seed: int = field(default=0, metadata={"help": "seed of the splits and synthetic data"})

    def __post_init__(self) -> None:
        if not self.n:
            raise SettingError("n", "", "give at least one calibration size")
        for n in self.n:
            at_least("n", n, 1)
        if not self.epsilon:
            raise SettingError("epsilon", "", "give at least one error budget")
        for epsilon in self.epsilon:
            open_unit("epsilon", epsilon)
        all_of("rule", self.rule, RULES)
        at_least("splits", self.splits, 1)
        at_least("n_test", self.n_test, 1)

    @property
    def rules(self) -> tuple[Rule, ...]:
        return tuple(check_rule(r) for r in self.rule)


def load_scored_pool(paths: Sequence[Path]) -> EpisodeBatch:
    episodes = [ScoredEpisode.from_dict(r) for path in paths for r in read_records(path)]
    if not episodes:
        raise ValueError(f"no scored episodes in {', '.join(map(str, paths))}")
    return EpisodeBatch.from_episodes(episodes)


def run_audit_grid(grid: AuditGrid, pool: EpisodeBatch | None = None) -> list[CoverageAudit]:
    """One audit per (n, epsilon, rule); synthetic data unless a pool is given."""
    if pool is not None and max(grid.n) >= pool.n_episodes:
        raise SettingError(
            "n", max(grid.n), f"must be below the {pool.n_episodes} scored episodes audited"
        )
    audits = []
    for n in grid.n:
        for epsilon in grid.epsilon:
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
                        n_splits=grid.splits,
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
