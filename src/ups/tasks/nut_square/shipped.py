"""The models, benchmark episodes and measurements shipped with the square-nut task.

They live in this package's ``assets`` folder, so the demo and the benchmarks run without
training; ``ups task nut-square ...`` regenerates each of them (see ``assets/*/manifest.json``
or the README for the commands).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from ups.policies.diffusion import DiffusionPolicy
from ups.world_models.loading import LearnedWorldModel, load_learned_world_model

ASSETS = "assets"
POLICY_DIR = "policy"
WORLD_MODEL_DIR = "world_model"
BENCHMARK_DIR = "benchmark"
FIDELITY_FILE = "fidelity.json"
"""Inside the world-model folder: the fidelity of the shipped world model, as measured."""
ENSEMBLE_DIR = "policy_ensemble"
"""EnsembleDAgger's members besides the base policy (``seed-N`` folders) and their
``threshold.json``."""
THRESHOLD_FILE = "threshold.json"


def asset_path(*parts: str) -> Path:
    """Path of a shipped asset (the package is installed as files, never zipped)."""
    with resources.as_file(resources.files(__package__).joinpath(ASSETS, *parts)) as path:
        return Path(path)


def shipped_policy() -> DiffusionPolicy:
    return DiffusionPolicy.load(asset_path(POLICY_DIR))


def shipped_world_model() -> LearnedWorldModel:
    return load_learned_world_model(asset_path(WORLD_MODEL_DIR))


def shipped_ensemble() -> tuple[tuple[Path, ...], float]:
    """The shipped ensemble members' folders and the threshold calibrated for them with the
    shipped policy (``ups task nut-square ensemble-threshold`` wrote it)."""
    folder = asset_path(ENSEMBLE_DIR)
    record = json.loads((folder / THRESHOLD_FILE).read_text())
    return tuple(folder / name for name in record["members"]), float(record["threshold"])


def shipped_fidelity() -> dict[str, Any] | None:
    path = asset_path(WORLD_MODEL_DIR, FIDELITY_FILE)
    if not path.exists():
        return None
    loaded: dict[str, Any] = json.loads(path.read_text())
    return loaded
