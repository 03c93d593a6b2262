"""Open a saved learned world model, whichever class wrote it.

A world-model directory names its class in ``config.json`` (``"kind"``), so commands take one
``--world-model-dir`` and the shipped model can change class without any caller changing.
"""

from __future__ import annotations

import json
from pathlib import Path

from ups.world_models.ensemble import KIND as ENSEMBLE
from ups.world_models.ensemble import EnsembleWorldModel
from ups.world_models.latent import CONFIG_FILE, LatentWorldModel
from ups.world_models.latent import KIND as LATENT

LearnedWorldModel = EnsembleWorldModel | LatentWorldModel
KINDS = (ENSEMBLE, LATENT)


def load_learned_world_model(directory: Path | str) -> LearnedWorldModel:
    """The model saved in ``directory`` by :meth:`EnsembleWorldModel.save` or
    :meth:`LatentWorldModel.save` (directories without a kind predate the ensemble: latent)."""
    config = Path(directory) / CONFIG_FILE
    if not config.exists():
        raise FileNotFoundError(
            f"{directory} has no {CONFIG_FILE}: point to a directory written by a task's "
            "train-world-model command"
        )
    kind = json.loads(config.read_text()).get("kind", LATENT)
    if kind == ENSEMBLE:
        return EnsembleWorldModel.load(directory)
    if kind == LATENT:
        return LatentWorldModel.load(directory)
    raise ValueError(f"{config} names world model kind {kind!r}; known kinds: {', '.join(KINDS)}")
