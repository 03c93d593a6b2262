"""Which checkpoints the pipeline stages pick up (the stages themselves: test_cli.py)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ups.policies.normalizer import MinMaxNormalizer
from ups.tasks.nut_square.pipeline import SHIPPED, TaskRoot, load_world_model
from ups.tasks.nut_square.presets import WORLD_MODEL
from ups.world_models.ensemble import EnsembleWorldModel, Scales

TINY = replace(WORLD_MODEL, members=2, hidden_dim=8, layers=1)


def _save_tiny(directory: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    scales = Scales(
        MinMaxNormalizer.fit(rng.normal(size=(10, TINY.obs_dim))),
        MinMaxNormalizer.fit(rng.normal(size=(10, TINY.action_dim))),
        np.ones(TINY.obs_dim, np.float32),
    )
    EnsembleWorldModel.create(TINY, scales, seed=seed).save(directory)


def test_the_newest_world_model_of_the_root_wins(tmp_path: Path) -> None:
    root = TaskRoot(tmp_path)
    assert load_world_model(None, root)[1] == SHIPPED
    _save_tiny(root.world_model, seed=1)
    assert load_world_model(None, root)[1] == str(root.world_model)
    _save_tiny(root.world_model_finetuned, seed=2)
    model, name = load_world_model(None, root)
    assert name == str(root.world_model_finetuned) and model.config == TINY
    # an explicit choice overrides the root's own
    assert load_world_model(str(root.world_model), root)[1] == str(root.world_model)


def test_a_directory_without_weights_says_what_to_pass(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="train-world-model command"):
        load_world_model(str(tmp_path / "missing"), TaskRoot(tmp_path))
