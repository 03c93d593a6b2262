"""Does the world-model ensemble know when its imagined narration is wrong?

    .venv/bin/python benchmarks/bench_world_model_uncertainty.py [--world-model DIR]
        [--starts 5] [--k 10] [--out runs/wm-uncertainty.json]

On held-out states (the held-out rollouts of ``ups reproduce sim``, which no model was trained
on), K interleaved proposals per phase start are imagined by the ensemble's mean and executed
closed loop in the simulator. Per phase: how often the imagined narration is wrong, how well
the members' spread and "the members narrate differently" rank wrong narrations above right ones
(AUROC), and how often the real outcome is among the options when a plan is offered as each of
its members' outcomes (coverage against real outcomes, before and after splitting).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import track
from rich.table import Table

from ups.imagine.interleave import propose, realise
from ups.policies.dataset import load_trajectories
from ups.tasks.nut_square.fidelity import phase_start_histories
from ups.tasks.nut_square.layout import OBS_LAYOUT
from ups.tasks.nut_square.narrator import NutSquareNarrator
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS
from ups.tasks.nut_square.shipped import shipped_policy
from ups.tasks.nut_square.simulator import SimulatorWorldModel
from ups.world_models.ensemble import EnsembleWorldModel
from ups.world_models.fidelity import narrated_key
from ups.world_models.loading import load_learned_world_model
from ups.world_models.uncertainty import UncertainCase, member_narrations, summarise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world-model", type=Path, default=None, help="default: the shipped one")
    parser.add_argument(
        "--held-out", type=Path, default=Path("runs/nut-square/held_out/rollouts.hdf5")
    )
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/wm-uncertainty.json"))
    args = parser.parse_args()
    if not args.held_out.exists():
        parser.error(f"{args.held_out} does not exist: run `ups reproduce sim` (held_out step)")
    torch.set_num_threads(1)
    if args.world_model is None:
        from ups.tasks.nut_square.shipped import shipped_world_model

        model = shipped_world_model()
    else:
        model = load_learned_world_model(args.world_model)
    if not isinstance(model, EnsembleWorldModel):
        parser.error("the world model is not an ensemble: its members are what is measured")
    policy, simulator, narrator = shipped_policy(), SimulatorWorldModel(), NutSquareNarrator()
    trajectories = load_trajectories(args.held_out, OBS_LAYOUT, with_states=True)
    generator = np.random.default_rng(args.seed)
    cases: list[UncertainCase] = []
    starts = phase_start_histories(trajectories[: args.starts])
    for phase, history in track(starts, description="held-out phase starts"):
        proposals = propose(policy, model, history, args.k, PHASE_HORIZONS[phase], generator)
        real = realise(policy, simulator, history, proposals, generator)
        members, spread = member_narrations(model, history, proposals.actions, narrator, phase)
        for plan in range(args.k):
            actions = proposals.actions[plan]
            cases.append(
                UncertainCase(
                    phase,
                    narrated_key(narrator, real[plan], actions, phase),
                    narrated_key(narrator, proposals.observations[plan], actions, phase),
                    members[plan],
                    float(spread[plan]),
                )
            )
    summaries = summarise(cases)
    table = Table(title=f"World-model uncertainty against real outcomes ({args.starts} starts)")
    columns = ("phase", "cases", "wrong", "AUROC spread", "AUROC split", "coverage", "split cov.")
    for column in (*columns, "options/plan"):
        table.add_column(column)
    for s in summaries:
        table.add_row(
            s.phase,
            str(s.cases),
            f"{s.error_rate:.2f}",
            f"{s.spread_auroc:.2f}",
            f"{s.split_auroc:.2f}",
            f"{s.coverage:.2f}",
            f"{s.coverage_split:.2f}",
            f"{s.options_per_plan:.2f}",
        )
    Console().print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    document = {"world_model": str(args.world_model or "shipped"), "starts": args.starts}
    document["phases"] = [s.to_dict() for s in summaries]
    document["cases"] = [c.__dict__ for c in cases]
    args.out.write_text(json.dumps(document, indent=1) + "\n")


if __name__ == "__main__":
    main()
