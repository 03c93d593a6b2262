"""Calibration speed: the vectorised engine against a pure-Python loop.

Calibrates sequence-level CP on N episodes of M queries with K options (default: 10^6 x 3 x 11)
and prints a table of wall-clock times. Run:

    .venv/bin/python benchmarks/bench_calibration.py [--n 1000000] [--repeats 3]

The pure-Python loop uses the scalar reference functions (``episode_score`` and a sort), so the
ratio is the price of calibrating without the batch representation.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from rich.console import Console
from rich.table import Table

from ups.conformal import EpisodeBatch, SequenceConformalPredictor, episode_score, quantile_rank


def synthetic(
    n: int, m: int, k: int, seed: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(k), size=(n, m))
    true_mask = np.zeros((n, m, k), dtype=bool)
    true_mask[np.arange(n)[:, None], np.arange(m)[None, :], rng.integers(k, size=(n, m))] = True
    second = rng.uniform(size=(n, m)) < 0.3  # some queries are ambiguous: two true options
    true_mask[np.arange(n)[:, None], np.arange(m)[None, :], rng.integers(k, size=(n, m))] |= second
    return probs, true_mask


def timed(function: Callable[[], float], repeats: int) -> tuple[float, float]:
    times, value = [], math.nan
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--m", type=int, default=3)
    parser.add_argument("--k", type=int, default=11)
    parser.add_argument("--epsilon", type=float, default=0.15)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--python-n", type=int, default=None, help="episodes for the Python loop")
    args = parser.parse_args()

    probs, true_mask = synthetic(args.n, args.m, args.k, seed=0)
    batch = EpisodeBatch.from_arrays(probs, true_mask)

    def vectorised() -> float:
        return SequenceConformalPredictor(args.epsilon).fit_batch(batch).qhat

    python_n = args.python_n or args.n
    rows = probs[:python_n].tolist()
    labels = [
        [set(np.flatnonzero(q).tolist()) for q in episode] for episode in true_mask[:python_n]
    ]

    def pure_python() -> float:
        scores = sorted(episode_score(p, t) for p, t in zip(rows, labels, strict=True))
        rank = quantile_rank(len(scores), args.epsilon)
        return math.inf if rank > len(scores) else scores[rank - 1]

    vector_time, vector_qhat = timed(vectorised, args.repeats)
    python_time, python_qhat = timed(pure_python, 1)
    scale = args.n / python_n
    if python_n == args.n:
        assert vector_qhat == python_qhat, (vector_qhat, python_qhat)

    table = Table(title=f"Sequence-level CP calibration, {args.n:,} episodes x {args.m} x {args.k}")
    for column in ("implementation", "episodes timed", "time (s)", "time for N (s)", "q-hat"):
        table.add_column(column, justify="right")
    table.add_row(
        "vectorised numpy",
        f"{args.n:,}",
        f"{vector_time:.3f}",
        f"{vector_time:.3f}",
        f"{vector_qhat:.6f}",
    )
    table.add_row(
        "pure Python loop",
        f"{python_n:,}",
        f"{python_time:.3f}",
        f"{python_time * scale:.3f}",
        f"{python_qhat:.6f}",
    )
    console = Console()
    console.print(table)
    console.print(f"speed-up of the vectorised engine: {python_time * scale / vector_time:.0f}x")


if __name__ == "__main__":
    main()
