"""Speed of the nut_square simulator: stepping, resets, expert episodes, simulator imagination.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_env.py [--episodes 10]``.
Timings on these shared 2-core machines vary by 20-30% from run to run; each figure is the
median of ``--repeats`` measurements.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from rich.console import Console
from rich.table import Table

from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.outcomes import MODES, PHASE_HORIZONS
from ups.tasks.nut_square.render import OutcomeRenderer
from ups.tasks.nut_square.simulator import SimulatorWorldModel


def _median_seconds(run: Callable[[], None], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _steps_per_second(env: NutSquareEnv, steps: int, repeats: int, fast: bool) -> float:
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, size=(steps, 7))

    def run() -> None:
        env.reset(seed=0)
        for action in actions:
            if fast:
                env.apply(action)
            else:
                env.step(action)

    return steps / _median_seconds(run, repeats)


def _expert_episodes(env: NutSquareEnv, episodes: int) -> dict[str, tuple[float, float, float]]:
    """Per mode: success rate, mean seconds and mean steps per episode."""
    results: dict[str, tuple[float, float, float]] = {}
    for mode in MODES:
        successes, seconds, steps = 0, [], []
        for seed in range(episodes):
            start = time.perf_counter()
            obs, _ = env.reset(seed=1000 + seed)
            expert = ScriptedExpert(mode)
            info: dict[str, object] = {}
            for _ in range(400):
                obs, _, _, _, info = env.step(expert.act(obs))
                if expert.phase == "done":
                    break
            seconds.append(time.perf_counter() - start)
            steps.append(env.elapsed_steps)
            successes += info["outcome"] == mode
        results[mode] = (successes / episodes, float(np.mean(seconds)), float(np.mean(steps)))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=10, help="expert episodes per mode")
    parser.add_argument("--steps", type=int, default=300, help="steps per speed measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--k", type=int, default=10, help="imagined samples")
    args = parser.parse_args()

    rows: list[tuple[str, str]] = []
    env = NutSquareEnv()
    rows.append(
        (
            "env.step, low-dim (steps/s)",
            f"{_steps_per_second(env, args.steps, args.repeats, False):.0f}",
        )
    )
    rows.append(
        (
            "env.apply, no observation (steps/s)",
            f"{_steps_per_second(env, args.steps, args.repeats, True):.0f}",
        )
    )

    def resets() -> None:
        for seed in range(20):
            env.reset(seed=seed)

    reset = _median_seconds(resets, args.repeats)
    rows.append(("reset, hard_reset=False (ms)", f"{1000 * reset / 20:.1f}"))
    cams = NutSquareEnv(cameras=True)
    rows.append(
        (
            "env.step, 2 cameras 84x84 (steps/s)",
            f"{_steps_per_second(cams, args.steps // 5, args.repeats, False):.1f}",
        )
    )
    cams.close()
    for mode, (rate, seconds, steps) in _expert_episodes(env, args.episodes).items():
        rows.append((f"expert '{mode}': success over {args.episodes}", f"{rate:.0%}"))
        rows.append((f"expert '{mode}': s / episode (steps)", f"{seconds:.2f} ({steps:.0f})"))

    model = SimulatorWorldModel()
    obs, _ = env.reset(seed=0)
    state = model.start([obs], k=args.k)
    for phase, horizon in PHASE_HORIZONS.items():
        actions = np.random.default_rng(1).uniform(-0.3, 0.3, size=(args.k, horizon, 7))

        def imagine(plans: npt.NDArray[np.float64] = actions) -> None:
            model.imagine(state, plans, np.random.default_rng(0))

        latency = _median_seconds(imagine, args.repeats)
        rows.append(
            (f"simulator imagination K={args.k} x T={horizon} ({phase}) (s)", f"{latency:.2f}")
        )

    renderer = OutcomeRenderer(size=128)

    def draw() -> None:
        renderer.render(obs.low_dim)

    picture = _median_seconds(draw, args.repeats)
    rows.append(("render_outcome 128x128 (ms)", f"{1000 * picture:.0f}"))
    renderer.close()

    table = Table(title="nut_square simulator")
    table.add_column("measurement")
    table.add_column("value", justify="right")
    for name, value in rows:
        table.add_row(name, value)
    Console().print(table)


if __name__ == "__main__":
    main()
