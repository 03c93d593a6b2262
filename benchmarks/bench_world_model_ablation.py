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

Beside the closed-loop agreement the table gives each model's open-loop error on the same
held-out trajectories: its members unrolled over their recorded actions for 16, 64 and 128
steps from the same windows (:func:`rollout_loss`, the training loss's normalised units), so a
recipe's effect on short- and long-horizon precision can be set against its effect in closed
loop.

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
from functools import cache, partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from ups.parallel import Parallelism
from ups.policies.dataset import Trajectory, load_trajectories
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
from ups.world_models.ensemble_training import train_ensemble_world_model, windows_loss
from ups.world_models.fidelity import proposal_comparisons, score
from ups.world_models.training import SequenceWindows

OPEN_LOOP_HORIZONS = (16, 64, 128)
OPEN_LOOP_WINDOWS = 64
"""Windows per member and horizon of the open-loop error."""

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
    batch_size: int = WORLD_MODEL_TRAINING.batch_size
    """Windows per member and step: longer windows take fewer, for the same steps a batch."""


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
    # losses unrolled over a place phase's median length (133 steps) or half of it, with as
    # many imagined steps a batch as the shipped recipe (64 windows of 16 steps)
    "window-64": Variant(WORLD_MODEL, 64, batch_size=16),
    "window-128": Variant(WORLD_MODEL, 128, batch_size=8),
    # the same windows as many a batch as the shipped recipe's: four times its work a step
    "window-64-full-batch": Variant(WORLD_MODEL, 64),
    # more capacity, for a lower short-horizon error: twice as wide, or one layer deeper
    "hidden-512": Variant(replace(WORLD_MODEL, hidden_dim=512), ROLLOUT_STEPS),
    "layers-4": Variant(replace(WORLD_MODEL, layers=4), ROLLOUT_STEPS),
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
    held_out = load_trajectories(
        held_out_file, OBS_LAYOUT, with_states=True, executed_actions=True
    )[args.first : args.first + args.starts]
    histories = phase_start_histories(held_out)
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

    def open_loop(model: Callable[[], EnsembleWorldModel], measured: Path) -> dict[str, float]:
        """The kept open-loop errors, or the model's measured and kept."""
        if not measured.exists():
            errors = open_loop_errors(model(), held_out, args.seed)
            measured.parent.mkdir(parents=True, exist_ok=True)
            measured.write_text(json.dumps(errors, indent=1) + "\n")
        return dict(json.loads(measured.read_text()))

    def variant_model(variant: Variant, folder: Path) -> EnsembleWorldModel:
        if (folder / WEIGHTS_FILE).exists():
            return EnsembleWorldModel.load(folder)
        training = replace(WORLD_MODEL_TRAINING, steps=args.steps, batch_size=variant.batch_size)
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

    # each model is made (trained or loaded) at most once, and only if a measurement needs it
    models: dict[str, tuple[Callable[[], EnsembleWorldModel], Path]] = {
        name: (cache(partial(variant_model, VARIANTS[name], folder)), folder)
        for name in names
        for folder in [args.out / f"{name}-{args.steps}"]
    }
    for name, (folder, digest) in trained.items():
        measured = args.out / f"measured-{name}-{digest[:12]}"
        models[name] = (cache(partial(EnsembleWorldModel.load, folder)), measured)
    results = {
        name: {
            **agreement(model, folder / "agreement.json"),
            "open_loop": open_loop(model, folder / "open_loop.json"),
        }
        for name, (model, folder) in models.items()
    }
    last = args.first + args.starts - 1
    table = Table(title=f"proposal agreement, held-out starts {args.first}-{last}")
    horizons = " / ".join(str(h) for h in OPEN_LOOP_HORIZONS)
    for column in ("variant", "grasp", "place", "place confusions", f"open loop {horizons}"):
        table.add_column(column)
    for name, phases in results.items():
        grasp, place = phases.get("grasp", {}), phases.get("place", {})
        confusions = sorted(place.get("confusion", {}).items(), key=lambda item: -item[1])
        table.add_row(
            name,
            f"{grasp.get('agreement', float('nan')):.0%} of {grasp.get('compared', 0)}",
            f"{place.get('agreement', float('nan')):.0%} of {place.get('compared', 0)}",
            ", ".join(f"{pair} {count}" for pair, count in confusions[:4]),
            " / ".join(f"{error:.4f}" for error in phases["open_loop"].values()),
        )
    Console().print(table)
    (args.out / "ablation.json").write_text(json.dumps(results, indent=1) + "\n")


def open_loop_errors(
    model: EnsembleWorldModel, trajectories: list[Trajectory], seed: int
) -> dict[str, float]:
    """The members' error unrolled over each of :data:`OPEN_LOOP_HORIZONS` steps of recorded
    actions, from windows drawn with ``seed`` (the same for every model of equal size)."""
    errors = {}
    for steps in OPEN_LOOP_HORIZONS:
        windows = SequenceWindows.from_trajectories(trajectories, steps + 2, front_padding=1)
        drawn = np.random.default_rng(seed).integers(
            0, len(windows), size=model.config.members * OPEN_LOOP_WINDOWS
        )
        with torch.no_grad():
            errors[str(steps)] = windows_loss(model, windows, drawn).item()
    return errors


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
