"""Speed of the learned models of the square-nut task, on one CPU thread.

    .venv/bin/python benchmarks/bench_models.py [--repeats 5] [--train-steps 50] [--residual DIR]

Measures: policy sampling for K=10 in one batched call against 10 sequential calls;
imagining K x T steps with the shipped world-model ensemble against the simulator (target:
both phases <= 1 s); the full interleaved
proposal loop (policy + world model) for each phase horizon, and with ``--residual`` (a
residual + gate folder of ``ups learn train``) the same loop for the combined policy, which is
imagined one step at a time since each action is corrected at its own imagined observation;
training time per step (and the
preset's total) for the policy and the world model; and that two trainings with the same seed
write byte-identical weights. The shipped models are used when present (latency does not
depend on the weights, only on the architecture).
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from rich.console import Console
from rich.table import Table

from ups.imagine.interleave import propose
from ups.imagine.protocols import Observation, Policy, WorldModel
from ups.learn.combined import CombinedPolicy
from ups.learn.training import corrections_problem, load_corrections
from ups.policies.dataset import load_trajectories
from ups.policies.diffusion import WEIGHTS_FILE
from ups.policies.train_diffusion import train_diffusion_policy
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.layout import OBS_LAYOUT
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS
from ups.tasks.nut_square.presets import (
    POLICY,
    POLICY_TRAINING,
    ROLLOUT_STEPS,
    WORLD_MODEL,
    WORLD_MODEL_TRAINING,
)
from ups.tasks.nut_square.shipped import shipped_policy, shipped_world_model
from ups.tasks.nut_square.simulator import SimulatorWorldModel
from ups.world_models.ensemble_training import train_ensemble_world_model

K = 10


def _imagine(
    model: WorldModel[Any],
    history: list[Observation],
    actions: npt.NDArray[np.floating[Any]],
    rng: np.random.Generator,
) -> object:
    """One imagination of K plans from the history (what the proposer pays per call)."""
    return model.imagine(model.start(history, K), actions, rng)


def timed(function: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``function`` in seconds (after one warm-up call)."""
    function()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--train-steps", type=int, default=50)
    parser.add_argument("--demos", type=Path, default=Path("runs/nut-square/demos.hdf5"))
    parser.add_argument("--residual", type=Path, default=None, help="residual + gate folder")
    args = parser.parse_args()
    problem = corrections_problem(args.residual) if args.residual is not None else None
    if problem is not None:
        parser.error(f"--residual {args.residual}: {problem}")
    torch.set_num_threads(1)
    rows: list[tuple[str, str, str]] = []

    policy = shipped_policy()
    world_model = shipped_world_model()
    policies: list[tuple[str, Policy]] = [("", policy)]
    if args.residual is not None:
        corrections = load_corrections(args.residual)
        combined = CombinedPolicy(policy, corrections.residual, corrections.gate)
        policies.append((", combined policy", combined))
    env = NutSquareEnv()
    first, _ = env.reset(seed=0)
    history = [first, first]
    stacked = np.stack([o.low_dim for o in history])[None]
    rng = np.random.default_rng(0)

    batched = timed(lambda: policy.sample(stacked, K, rng), args.repeats)
    sequential = timed(lambda: [policy.sample(stacked, 1, rng) for _ in range(K)], args.repeats)
    rows.append(("policy sample, K=10 batched", f"{batched * 1e3:.1f} ms", "one call"))
    rows.append(
        (
            "policy sample, 10 sequential calls",
            f"{sequential * 1e3:.1f} ms",
            f"x{sequential / batched:.1f}",
        )
    )

    simulator = SimulatorWorldModel(NutSquareEnv())
    for phase, horizon in PHASE_HORIZONS.items():
        actions = rng.uniform(-1, 1, size=(K, horizon, 7))
        learned = timed(partial(_imagine, world_model, history, actions, rng), args.repeats)
        sim = timed(partial(_imagine, simulator, history, actions, rng), max(1, args.repeats // 2))
        rows.append(
            (f"imagine K=10 x T={horizon} ({phase}), learned", f"{learned * 1e3:.0f} ms", "")
        )
        rows.append(
            (
                f"imagine K=10 x T={horizon} ({phase}), simulator",
                f"{sim * 1e3:.0f} ms",
                f"x{sim / learned:.1f} learned",
            )
        )
        for name, model in (("learned", world_model), ("simulator", simulator)):
            for label, proposer in policies:
                loop = timed(
                    partial(propose, proposer, model, history, K, horizon, rng),
                    max(1, args.repeats // 2),
                )
                rows.append(
                    (f"interleaved proposals K=10, T={horizon}, {name}{label}", f"{loop:.2f} s", "")
                )

    if args.demos.exists():
        demos = load_trajectories(args.demos, OBS_LAYOUT)
        executed = load_trajectories(args.demos, OBS_LAYOUT, executed_actions=True)
        with tempfile.TemporaryDirectory() as scratch:
            root = Path(scratch)
            config = replace(POLICY_TRAINING, steps=args.train_steps, checkpoint_every=10**9)
            started = time.perf_counter()
            train_diffusion_policy(demos, POLICY, config, root / "p1")
            per_step = (time.perf_counter() - started) / args.train_steps
            total = per_step * POLICY_TRAINING.steps / 60
            rows.append(
                ("policy training step", f"{per_step * 1e3:.0f} ms", f"~{total:.0f} min for preset")
            )
            train_diffusion_policy(demos, POLICY, config, root / "p2")
            same = _sha(root / "p1" / WEIGHTS_FILE) == _sha(root / "p2" / WEIGHTS_FILE)
            rows.append(
                ("policy retrained, same weights bytes", str(same), f"{args.train_steps} steps")
            )

            wm_steps = max(args.train_steps // 5, 2)
            wm_config = replace(WORLD_MODEL_TRAINING, steps=wm_steps, checkpoint_every=10**9)
            started = time.perf_counter()
            train_ensemble_world_model(executed, WORLD_MODEL, wm_config, ROLLOUT_STEPS, root / "w1")
            per_step = (time.perf_counter() - started) / wm_steps
            total = per_step * WORLD_MODEL_TRAINING.steps / 60
            rows.append(
                (
                    "world-model training step",
                    f"{per_step * 1e3:.0f} ms",
                    f"~{total:.0f} min for preset",
                )
            )
            train_ensemble_world_model(executed, WORLD_MODEL, wm_config, ROLLOUT_STEPS, root / "w2")
            same = _sha(root / "w1" / WEIGHTS_FILE) == _sha(root / "w2" / WEIGHTS_FILE)
            rows.append(
                ("world model retrained, same weights bytes", str(same), f"{wm_steps} steps")
            )
    else:
        rows.append(("training", "skipped", f"no demos at {args.demos}"))

    table = Table(title="ups models on one CPU thread (median of repeats)")
    for column in ("measurement", "value", "note"):
        table.add_column(column)
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


if __name__ == "__main__":
    main()
