"""The world-model ablation: train each recipe variant, then measure its proposals in reality.

    .venv/bin/python benchmarks/bench_world_model_ablation.py [--variants shipped,unconstrained]
        [--steps 6000] [--first 10] [--starts 10] [--k 10] [--workers 1] [--out runs/wm-ablation]
        [--data DEMOS ROLLOUTS ...]

Each variant is the shipped recipe (``presets.WORLD_MODEL``, ``WORLD_MODEL_TRAINING``) with one
change; all are trained on the pipeline root's demos and rollouts (``ups reproduce sim`` makes
them) with one torch thread. From each held-out phase start in ``[first, first + starts)`` the
shipped policy proposes K interleaved plans with the variant, and the simulator executes them
closed loop: the table is how often the imagined narration is the real one, per phase. The
default starts, 10-19, are the ones recipes were selected on; starts 0-9 are the report's
(``ups task nut-square fidelity``), so selecting here does not touch the reported figures.

``unconstrained`` with ``--steps 3000`` is the recipe shipped before the constraints. Trained
variants and their measurements are kept under ``--out`` and reused when rerun.

``--measure NAME=DIR ...`` adds world models trained elsewhere (``ups task nut-square
train-world-model``, e.g. on other data or fine-tuned) to the same table, measured the same way;
their measurements are kept under ``--out`` by the weights' sha256. ``--variants ''`` measures
only those.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from rich.console import Console
from rich.table import Table

from ups.parallel import Parallelism
from ups.policies.dataset import load_trajectories
from ups.runs import file_sha256
from ups.tasks.nut_square.fidelity import phase_start_histories
from ups.tasks.nut_square.layout import (
    OBS_LAYOUT,
    FieldTies,
    nut_pose_dimensions,
    tied_dimensions,
)
from ups.tasks.nut_square.narrator import NutSquareNarrator
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS
from ups.tasks.nut_square.pipeline import TaskRoot, load_policy, single_thread
from ups.tasks.nut_square.presets import ROLLOUT_STEPS, WORLD_MODEL, WORLD_MODEL_TRAINING
from ups.tasks.nut_square.simulator import SimulatorWorldModel
from ups.world_models.ensemble import WEIGHTS_FILE, EnsembleWorldModel, EnsembleWorldModelConfig
from ups.world_models.ensemble_training import train_ensemble_world_model
from ups.world_models.fidelity import proposal_comparisons, score

# The nut's position follows the gripper's (rather than the relative fields the absolute ones).
FOLLOW_THE_GRIPPER: FieldTies = {
    "nut_pos": (("eef_pos", 1.0), ("nut_to_eef", 1.0)),
    "nut_to_peg": (("nut_pos", 1.0),),
}


class Variant(NamedTuple):
    config: EnsembleWorldModelConfig
    window: int
    """Steps a training window is unrolled over."""
    moving_scale: float = 0.0
    """Weight of the moving-group loss (``rollout_loss``)."""


MOVING_NUT = replace(WORLD_MODEL, moving_groups=nut_pose_dimensions())
VARIANTS: dict[str, Variant] = {
    "shipped": Variant(WORLD_MODEL, ROLLOUT_STEPS),
    "unconstrained": Variant(replace(WORLD_MODEL, tied_changes=(), unit_vectors=()), ROLLOUT_STEPS),
    "follow-the-gripper": Variant(
        replace(WORLD_MODEL, tied_changes=tied_dimensions(FOLLOW_THE_GRIPPER)), ROLLOUT_STEPS
    ),
    "window-32": Variant(WORLD_MODEL, 32),
    # one transition per executed chunk of the policy (its action horizon, 4): the same
    # 16 transitions a window as the shipped recipe cover 64 steps; 8 cover 32
    "chunk-4": Variant(replace(WORLD_MODEL, chunk_steps=4), 64),
    "chunk-4-window-32": Variant(replace(WORLD_MODEL, chunk_steps=4), 32),
    # the nut's pose changes in proportion to the predicted probability that it moves,
    # learned from the loss alone or also from whether the real nut moved
    "moving-nut-unsupervised": Variant(MOVING_NUT, ROLLOUT_STEPS),
    "moving-nut": Variant(MOVING_NUT, ROLLOUT_STEPS, moving_scale=1.0),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--steps", type=int, default=WORLD_MODEL_TRAINING.steps)
    parser.add_argument("--root", type=Path, default=Path("runs/nut-square"))
    parser.add_argument(
        "--data",
        type=Path,
        nargs="+",
        help="training trajectories (default: the root's demos and rollouts)",
    )
    parser.add_argument("--first", type=int, default=10)
    parser.add_argument("--starts", type=int, default=10)
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1234)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/wm-ablation"))
    parser.add_argument(
        "--measure",
        nargs="*",
        default=[],
        metavar="NAME=DIR",
        help="also measure these trained world models (folders with config.json and weights)",
    )
    args = parser.parse_args()
    names = [n for n in args.variants.split(",") if n]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}: choose from {', '.join(VARIANTS)}")
    trained = _trained_models(parser, args.measure)
    if not names and not trained:
        parser.error("nothing to measure: give --variants or --measure")
    root = TaskRoot(args.root)
    data = args.data or [root.demos, root.rollouts / "rollouts.hdf5"]
    held_out_file = root.held_out / "rollouts.hdf5"
    missing = [str(p) for p in [*data, held_out_file] if not p.exists()]
    if missing:
        parser.error(f"{', '.join(missing)} missing: run `ups reproduce sim` to make the data")
    single_thread()
    trajectories = [
        t
        for path in (data if names else [])
        for t in load_trajectories(path, OBS_LAYOUT, executed_actions=True)
    ]
    held_out = load_trajectories(held_out_file, OBS_LAYOUT, with_states=True)
    histories = phase_start_histories(held_out[args.first : args.first + args.starts])
    policy, _ = load_policy("shipped", root)

    def agreement(
        model: Callable[[], EnsembleWorldModel], measured: Path
    ) -> dict[str, dict[str, Any]]:
        """The kept measurement, or the model's (made only then) measured and kept."""
        if not measured.exists():
            comparisons = proposal_comparisons(
                policy,
                model(),
                SimulatorWorldModel,
                histories,
                args.k,
                PHASE_HORIZONS,
                np.random.default_rng(args.seed),
                Parallelism(workers=args.workers),
            )
            fidelity = [f.to_dict() for f in score(comparisons, NutSquareNarrator())]
            measured.parent.mkdir(parents=True, exist_ok=True)
            measured.write_text(json.dumps(fidelity, indent=1) + "\n")
        return {f["phase"]: f for f in json.loads(measured.read_text())}

    def variant_model(variant: Variant, folder: Path) -> EnsembleWorldModel:
        if (folder / WEIGHTS_FILE).exists():
            return EnsembleWorldModel.load(folder)
        training = replace(WORLD_MODEL_TRAINING, steps=args.steps)
        model, _ = train_ensemble_world_model(
            trajectories,
            variant.config,
            training,
            variant.window,
            folder,
            moving_scale=variant.moving_scale,
            progress=True,
        )
        return model

    results = {}
    for name in names:
        folder = args.out / f"{name}-{args.steps}"
        results[name] = agreement(
            partial(variant_model, VARIANTS[name], folder), folder / "agreement.json"
        )
    for name, (folder, digest) in trained.items():
        measured = args.out / f"measured-{name}-{digest[:12]}" / "agreement.json"
        results[name] = agreement(partial(EnsembleWorldModel.load, folder), measured)
    last = args.first + args.starts - 1
    table = Table(title=f"proposal agreement, held-out starts {args.first}-{last}")
    for column in ("variant", "grasp", "place", "place confusions"):
        table.add_column(column)
    for name, phases in results.items():
        grasp, place = phases.get("grasp", {}), phases.get("place", {})
        confusions = sorted(place.get("confusion", {}).items(), key=lambda item: -item[1])
        table.add_row(
            name,
            f"{grasp.get('agreement', float('nan')):.0%} of {grasp.get('compared', 0)}",
            f"{place.get('agreement', float('nan')):.0%} of {place.get('compared', 0)}",
            ", ".join(f"{pair} {count}" for pair, count in confusions[:4]),
        )
    Console().print(table)
    (args.out / "ablation.json").write_text(json.dumps(results, indent=1) + "\n")


def _trained_models(
    parser: argparse.ArgumentParser, specs: list[str]
) -> dict[str, tuple[Path, str]]:
    """``NAME=DIR`` specs as name -> (folder, sha256 of its weights), checked before any work."""
    trained = {}
    for spec in specs:
        name, _, folder = spec.partition("=")
        path = Path(folder)
        if not name or not folder or name in VARIANTS or name in trained:
            parser.error(f"--measure {spec}: give NAME=DIR with a new name for each model")
        if not (path / "config.json").exists() or not (path / WEIGHTS_FILE).exists():
            parser.error(f"--measure {spec}: {path} holds no trained world model")
        trained[name] = (path, file_sha256(path / WEIGHTS_FILE))
    return trained


if __name__ == "__main__":
    main()
