"""One loader for every learned world model: the directory says its class."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ups.policies.normalizer import MinMaxNormalizer
from ups.world_models.ensemble import EnsembleWorldModel, EnsembleWorldModelConfig, Scales
from ups.world_models.latent import CONFIG_FILE, LatentWorldModel, LatentWorldModelConfig
from ups.world_models.loading import load_learned_world_model

OBS = MinMaxNormalizer(np.ones(3, np.float32), np.zeros(3, np.float32))
ACTIONS = MinMaxNormalizer(np.ones(2, np.float32), np.zeros(2, np.float32))


def _ensemble(directory: Path) -> EnsembleWorldModel:
    config = EnsembleWorldModelConfig(obs_dim=3, action_dim=2, members=2, hidden_dim=4, layers=1)
    model = EnsembleWorldModel.create(config, Scales(OBS, ACTIONS, np.ones(3, np.float32)), 0)
    model.save(directory)
    return model


def _latent(directory: Path) -> LatentWorldModel:
    config = LatentWorldModelConfig(
        obs_dim=3, action_dim=2, embed_dim=4, deter_dim=4, stoch_dim=2, hidden_dim=4
    )
    model = LatentWorldModel.create(config, OBS, ACTIONS, seed=0)
    model.save(directory)
    return model


def test_each_directory_opens_as_the_class_that_saved_it(tmp_path: Path) -> None:
    ensemble, latent = _ensemble(tmp_path / "e"), _latent(tmp_path / "l")
    loaded_ensemble = load_learned_world_model(tmp_path / "e")
    loaded_latent = load_learned_world_model(tmp_path / "l")
    assert isinstance(loaded_ensemble, EnsembleWorldModel)
    assert loaded_ensemble.config == ensemble.config
    assert isinstance(loaded_latent, LatentWorldModel)
    assert loaded_latent.config == latent.config


def test_a_latent_directory_from_before_kinds_still_opens(tmp_path: Path) -> None:
    _latent(tmp_path)
    document = json.loads((tmp_path / CONFIG_FILE).read_text())
    del document["kind"]
    (tmp_path / CONFIG_FILE).write_text(json.dumps(document))
    assert isinstance(load_learned_world_model(tmp_path), LatentWorldModel)


def test_unknown_kinds_and_missing_directories_say_what_is_wrong(tmp_path: Path) -> None:
    _ensemble(tmp_path)
    document = json.loads((tmp_path / CONFIG_FILE).read_text())
    (tmp_path / CONFIG_FILE).write_text(json.dumps({**document, "kind": "dreamer"}))
    with pytest.raises(ValueError, match="kind 'dreamer'; known kinds: ensemble, latent"):
        load_learned_world_model(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"has no config\.json"):
        load_learned_world_model(tmp_path / "missing")
