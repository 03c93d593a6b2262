"""How much of a world model's fidelity the policy allows: outcomes under small observation noise.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python benchmarks/bench_policy_sensitivity.py
        [--sigmas 0,0.003] [--phase place] [--first 10] [--starts 10] [--k 10] [--seed 1234]
        [--noise-seed 0]

The fidelity measure (``ups task nut-square fidelity``, the world-model ablation) compares an
imagined plan with the same plan executed closed loop in the simulator: the policy replays the
sample's noise on what it observes. A plan whose outcome turns on millimetres disagrees with
any imperfect imagination, however good. Here the simulator is both worlds: each plan of K from
each held-out phase start runs once as it is and once with the policy reading every position
field with independent Gaussian noise of ``sigma`` metres at every call. The table is how often
the two are narrated alike. With sigma 0 it must be 100% (the replay is exact); with the
learned model's typical error it is a ceiling on the agreement that model can reach. The
starts and seeds are the ablation's (starts 10-19, policy seed 1234), so the plans are those
the ablation's place row compares.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rich.console import Console
from rich.progress import track
from rich.table import Table

from ups.imagine.interleave import propose
from ups.imagine.protocols import SeededPolicy
from ups.policies.dataset import load_trajectories
from ups.tasks.nut_square.fidelity import phase_start_histories
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT, obs_slice
from ups.tasks.nut_square.narrator import outcome_key
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS
from ups.tasks.nut_square.pipeline import TaskRoot, load_policy, single_thread
from ups.tasks.nut_square.simulator import SimulatorWorldModel

POSITION_FIELDS = ("eef_pos", "nut_pos", "nut_to_eef", "handle_to_eef", "nut_to_peg")


@dataclass
class NoisyObservations:
    """``policy`` reading its observation history with Gaussian noise on the position fields."""

    policy: SeededPolicy
    sigma: float
    generator: np.random.Generator

    def __post_init__(self) -> None:
        self.mask: npt.NDArray[np.float64] = np.zeros(OBS_DIM)
        for key in POSITION_FIELDS:
            self.mask[obs_slice(key)] = 1.0

    @property
    def obs_horizon(self) -> int:
        return self.policy.obs_horizon

    @property
    def action_horizon(self) -> int:
        return self.policy.action_horizon

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return self.policy.noise_shape

    def _noisy(self, history: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.floating[Any]]:
        noise: npt.NDArray[np.float64] = self.generator.normal(0.0, self.sigma, history.shape)
        return history + noise * self.mask

    def sample(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.floating[Any]]:
        return self.policy.sample(self._noisy(obs_history), k, generator)

    def sample_from_noise(
        self, obs_history: npt.NDArray[np.floating[Any]], noise: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.floating[Any]]:
        return self.policy.sample_from_noise(self._noisy(obs_history), noise)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigmas", default="0,0.003", help="noise levels in metres")
    parser.add_argument("--phase", default="place", choices=sorted(PHASE_HORIZONS))
    parser.add_argument("--root", type=Path, default=Path("runs/nut-square"))
    parser.add_argument("--first", type=int, default=10)
    parser.add_argument("--starts", type=int, default=10)
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1234)
    parser.add_argument(
        "--noise-seed", type=int, default=0, help="seed of the observation noise, at each start"
    )
    args = parser.parse_args()
    try:
        sigmas = [float(s) for s in args.sigmas.split(",")]
    except ValueError:
        parser.error(f"--sigmas must be comma-separated numbers, got {args.sigmas!r}")
    if any(s < 0 for s in sigmas):
        parser.error(f"noise levels must not be negative: {sigmas}")
    held_out_file = TaskRoot(args.root).held_out / "rollouts.hdf5"
    if not held_out_file.exists():
        parser.error(f"{held_out_file} missing: run `ups reproduce sim` to make the data")
    single_thread()
    held_out = load_trajectories(held_out_file, OBS_LAYOUT, with_states=True)
    histories = phase_start_histories(held_out[args.first : args.first + args.starts])
    # the seeds of every start, as the fidelity measure draws them, then this phase's starts
    seeds = np.random.default_rng(args.seed).integers(2**63, size=len(histories))
    starts = [(h, int(s)) for (p, h), s in zip(histories, seeds, strict=True) if p == args.phase]
    policy, _ = load_policy("shipped", args.root)
    simulator = SimulatorWorldModel()
    horizon = PHASE_HORIZONS[args.phase]
    agreed = dict.fromkeys(sigmas, 0)
    compared = 0
    for history, seed in track(starts, description=f"{args.phase} starts"):
        generator = np.random.default_rng(seed)
        clean = propose(policy, simulator, history, args.k, horizon, generator)
        reference = [outcome_key(o, args.phase) for o in clean.observations]
        for sigma in sigmas:
            noisy = NoisyObservations(policy, sigma, np.random.default_rng(args.noise_seed))
            observed = propose(
                noisy, simulator, history, args.k, horizon, generator, noises=clean.noises
            ).observations
            agreed[sigma] += sum(
                outcome_key(o, args.phase) == r for o, r in zip(observed, reference, strict=True)
            )
        compared += args.k
    last = args.first + args.starts - 1
    table = Table(title=f"{args.phase} outcomes alike, held-out starts {args.first}-{last}")
    for column in ("observation noise", "alike"):
        table.add_column(column)
    for sigma in sigmas:
        table.add_row(f"{sigma * 1000:.1f} mm", f"{agreed[sigma] / compared:.0%} of {compared}")
    Console().print(table)


if __name__ == "__main__":
    main()
