"""Speed-up of episodes on worker processes, and of the simulator's K samples split over them.

1. ``ups bench sim --world-model simulator`` (its library call, :class:`SimBenchmark`) on a
   fixed small size, once per worker count, each in a fresh run directory with its own response
   cache: wall time, speed-up over the first count, and whether the records are identical.
2. The simulator world model's K interleaved proposals of each phase, imagined by one simulator
   and split over ``--split-workers`` processes (:class:`SplitSimulatorWorldModel`): median
   time of a proposal, the workers' start-up apart, and whether the proposals are identical.

Run when the machine is otherwise idle (the figures are wall times):
``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_parallel.py``; a smoke test of a few
minutes: ``... bench_parallel.py --n-calibration 1 --n-test 1 --k 2 --methods base --repeats 1``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from ups.bench.sim import SimBenchConfig, SimBenchmark
from ups.config import with_overrides
from ups.imagine.interleave import Proposals, propose
from ups.imagine.protocols import Observation, WorldModel
from ups.parallel import Parallelism
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS
from ups.tasks.nut_square.shipped import shipped_policy
from ups.tasks.nut_square.simulator import SimulatorWorldModel
from ups.tasks.nut_square.split_simulator import SplitSimulatorWorldModel

RECORDS = ("episodes", "scored", "traces", "interventions")
"""The run directory's record folders (the manifest, results and figures may differ)."""


def _records(run_dir: Path) -> dict[str, bytes]:
    return {
        str(path.relative_to(run_dir)): path.read_bytes()
        for folder in RECORDS
        for path in sorted((run_dir / folder).rglob("*"))
        if path.is_file()
    }


def bench_sim(config: SimBenchConfig, workers: list[int], root: Path) -> Table:
    """One run per worker count; a row each with every step's wall time beside the total, so
    that the steps which do not scale (a step's last items running alone, a worker's start-up)
    show."""
    runs: list[tuple[int, float, dict[str, float], dict[str, bytes]]] = []
    for count in workers:
        run_dir = root / f"workers-{count}"
        bench = SimBenchmark(
            config,
            run_dir,
            progress=False,
            cache_path=run_dir / "responses.sqlite3",
            parallelism=Parallelism(workers=count, ray=""),
        )
        started = time.perf_counter()
        bench.run_all()
        seconds = time.perf_counter() - started
        runs.append((count, seconds, dict(bench.step_seconds), _records(run_dir)))
        Console().print(f"{count} worker(s): {seconds:.0f} s, records in {run_dir}")
    table = Table(title=f"ups bench sim --world-model simulator, K={config.steering.proposer.k}")
    steps = list(runs[0][2])
    for header in ("workers", *[f"{step} (s)" for step in steps], "wall time (s)", "speed-up"):
        table.add_column(header, justify="right")
    table.add_column("records identical")
    _, first_seconds, first_steps, first_records = runs[0]
    for count, seconds, step_seconds, records in runs:
        table.add_row(
            str(count),
            *[
                f"{step_seconds[step]:.0f} ({first_steps[step] / step_seconds[step]:.2f}x)"
                for step in steps
            ],
            f"{seconds:.0f}",
            f"{first_seconds / seconds:.2f}x",
            "yes" if records == first_records else "NO",
        )
    return table


def _phase_starts() -> dict[str, list[Observation]]:
    """A real history at the start of each phase: a reset, and the scripted expert's lift."""
    env = NutSquareEnv()
    observation, _ = env.reset(seed=0)
    starts = {"grasp": [observation, observation]}
    expert = ScriptedExpert("left")
    history = [observation]
    while expert.phase == "grasp":
        observation, *_ = env.step(expert.act(observation))
        history.append(observation)
    starts["place"] = history[-2:]
    env.close()
    return starts


def _timed(
    model: WorldModel[Any], history: list[Observation], k: int, horizon: int, repeats: int
) -> tuple[float, Proposals]:
    """Median seconds of one K-sample proposal over a phase, and the proposal."""
    policy = shipped_policy()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        proposals = propose(policy, model, history, k, horizon, np.random.default_rng(0))
        times.append(time.perf_counter() - started)
    return statistics.median(times), proposals


def bench_split(k: int, workers: int, repeats: int) -> Table:
    table = Table(title=f"simulator world model: K={k} proposals, one simulator vs {workers}")
    for header in ("phase (steps)", "1 simulator (s)", f"{workers} workers (s)", "speed-up"):
        table.add_column(header, justify="right")
    table.add_column("identical")
    starts = _phase_starts()
    plain = SimulatorWorldModel()
    started = time.perf_counter()
    with SplitSimulatorWorldModel(workers) as split:
        # start the workers' simulators before timing (a worker starts on its first samples)
        state = split.start(starts["grasp"], 4 * workers)
        split.imagine(state, np.zeros((4 * workers, 1, 7)), np.random.default_rng(0))
        startup = time.perf_counter() - started
        for phase, history in starts.items():
            horizon = PHASE_HORIZONS[phase]
            one, expected = _timed(plain, history, k, horizon, repeats)
            many, got = _timed(split, history, k, horizon, repeats)
            same = np.array_equal(got.observations, expected.observations)
            table.add_row(
                f"{phase} ({horizon})",
                f"{one:.2f}",
                f"{many:.2f}",
                f"{one / many:.2f}x",
                "yes" if same else "NO",
            )
    plain.env.close()
    table.caption = f"starting the {workers} workers took {startup:.1f} s, once"
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", default="1,2", help="worker counts to compare")
    parser.add_argument(
        "--n-calibration", type=int, default=2, help="calibration pairs per category"
    )
    parser.add_argument("--n-test", type=int, default=1, help="test pairs per category")
    parser.add_argument("--k", type=int, default=10, help="proposals per phase")
    parser.add_argument("--methods", default="base,ups", help="closed-loop methods")
    parser.add_argument("--split-workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3, help="of each split measurement")
    parser.add_argument("--run-dir", type=Path, default=None, help="keep the runs here")
    args = parser.parse_args()

    config = with_overrides(
        SimBenchConfig(),
        {
            "n_calibration": args.n_calibration,
            "n_test": args.n_test,
            "scores": ("logits",),
            "methods": tuple(args.methods.split(",")),
            "steering": {
                "proposer": {"k": args.k, "world_model": "simulator"},
                "verifier": {"score": "logits"},
            },
        },
    )
    workers = [int(w) for w in args.workers.split(",")]
    console = Console()
    with tempfile.TemporaryDirectory() as scratch:
        root = args.run_dir or Path(scratch)
        console.print(bench_sim(config, workers, root))
    console.print(bench_split(args.k, args.split_workers, args.repeats))


if __name__ == "__main__":
    main()
