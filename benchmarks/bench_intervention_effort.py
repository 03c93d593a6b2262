"""Human effort of each way of collecting interventions, on `ups bench learn`'s stream.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python benchmarks/bench_intervention_effort.py \
        [--modes supervised teleoperated] [--baselines] [--n-calibration 20] [--stream 40] \
        [--n-test 10] [--budget 10] [--workers 1] [--out runs/bench-effort]

The collection step of :class:`ups.bench.learn.LearnBenchmark` alone (no residual training, no
re-deployment), once per UPS intervention mode (``ResolutionConfig.intervention``: the paper's
supervised sample, or the whole phase teleoperated), and with ``--baselines`` HG-DAgger and
EnsembleDAgger on the same stream. Each mode is its own ``ups bench learn`` run directory
(``OUT/<mode>``), so a rerun resumes and the same directory can later be completed by ``ups
bench learn --run-dir OUT/<mode> --n-calibration N --n-test N --stream N --budget N --no-oracle
[--intervention teleoperated]`` (the same settings). UPS is calibrated on the shifted condition's
calibration episodes (``--n-calibration`` per category), collects until ``--budget`` trajectories
had an intervention; effort = intervention steps / trajectory length, averaged over every
trajectory of the stream prefix (a trajectory with questions only counts one step). The table
of every mode run so far goes to ``OUT/effort.json`` and ``OUT/effort.png``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from ups.bench.figures import plot_effort
from ups.bench.learn import (
    ENSEMBLE_DAGGER,
    HG_DAGGER,
    UPS,
    LearnBenchConfig,
    LearnBenchmark,
    effort_summary,
)
from ups.parallel import Parallelism
from ups.steer.config import InterventionMode


def config_for(mode: str, args: argparse.Namespace) -> LearnBenchConfig:
    """``ups bench learn``'s configuration with these sizes, no oracle and this intervention
    mode: ``ups bench learn --run-dir OUT/<mode>`` with the same options completes the run."""
    base = LearnBenchConfig()
    steering = base.steering
    steering = replace(
        steering,
        proposer=replace(steering.proposer, oracle=False),
        resolution=replace(steering.resolution, intervention=InterventionMode(mode)),
    )
    return replace(
        base,
        stream=args.stream,
        budget=args.budget,
        n_calibration=args.n_calibration,
        n_test=args.n_test,
        steering=steering,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--modes", nargs="+", default=[m.value for m in InterventionMode], help="UPS modes"
    )
    parser.add_argument("--baselines", action="store_true", help="also HG- and EnsembleDAgger")
    parser.add_argument("--n-calibration", type=int, default=20)
    parser.add_argument("--n-test", type=int, default=10, help="(for a later ups bench learn)")
    parser.add_argument("--stream", type=int, default=40)
    parser.add_argument("--budget", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/bench-effort"))
    args = parser.parse_args()
    modes = [InterventionMode(m).value for m in args.modes]
    results = args.out / "effort.json"
    rows: dict[str, dict[str, Any]] = (
        json.loads(results.read_text()) if results.is_file() else {}
    )  # runs of other modes (e.g. on the other core) are kept, not overwritten
    for i, mode in enumerate(modes):
        baselines = (HG_DAGGER, ENSEMBLE_DAGGER) if args.baselines and i == 0 else ()
        collectors = (UPS, *baselines)
        benchmark = LearnBenchmark(
            config_for(mode, args),
            args.out / mode,
            parallelism=Parallelism(workers=args.workers),
        )
        for collector in collectors:
            lines = benchmark.collect(collector)
            efforts = np.array([line["effort"] for line in lines])
            error = float(efforts.std(ddof=1) / np.sqrt(len(efforts))) if len(lines) > 1 else 0.0
            name = f"UPS ({mode})" if collector == UPS else collector
            rows[name] = {**effort_summary(lines, args.budget), "effort_standard_error": error}
    table = Table(title="human effort on the collection stream (shifted condition)")
    columns = ("collector", "trajectories", "with intervention", "effort rate (± s.e.)", "success")
    for column in columns:
        table.add_column(column)
    for name, row in rows.items():
        table.add_row(
            name,
            str(row["trajectories"]),
            str(row["intervention_trajectories"]),
            f"{row['effort_rate']:.3f} ± {row['effort_standard_error']:.3f}",
            f"{row['success']:.2f}",
        )
    Console().print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(rows, indent=2) + "\n")
    plot_effort(rows, args.out / "effort.png")


if __name__ == "__main__":
    main()
