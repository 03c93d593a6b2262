"""The fidelity measure on a tiny trained world model, against cases whose outcome is known by
construction: a point mass pushed right or left ends on that side."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from ups.imagine.protocols import ImaginedOutcome, Narration
from ups.policies.dataset import Trajectory
from ups.policies.training import TrainConfig
from ups.world_models.ensemble import EnsembleWorldModel, EnsembleWorldModelConfig
from ups.world_models.ensemble_training import fit_scales, train_ensemble_world_model
from ups.world_models.fidelity import replay_comparisons, score
from world_models.point_mass import STEP, point_mass

STEPS = 20


class SideNarratorForTests:
    """Test narrator: which side of x = 0 the point mass ends on."""

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> Narration:
        side = "right" if float(outcome.observations[-1, 0]) > 0 else "left"
        return Narration(f"ends on the {side}", side)


def _pushed(start_x: float, command: float) -> Trajectory:
    """Constant command for STEPS steps: x ends at start_x + STEPS * STEP * command."""
    observations, position, velocity = [], np.array([start_x, 0.0]), np.zeros(2)
    for _ in range(STEPS + 1):
        observations.append(np.concatenate([position, velocity]))
        velocity = np.array([command, 0.0])
        position = position + STEP * velocity
    actions = np.tile([command, 0.0], (STEPS + 1, 1))
    return Trajectory("pushed", np.asarray(observations, np.float32), actions.astype(np.float32))


# Ends at x = +1.5, -1.5, +1.3, -1.3: the first two cross x = 0, the last two do not.
CASES = [_pushed(-0.5, 1.0), _pushed(0.5, -1.0), _pushed(0.3, 0.5), _pushed(-0.3, -0.5)]


def _windows(observations: npt.NDArray[np.floating[Any]]) -> dict[str, tuple[int, int]]:
    return {"move": (0, len(observations) - 1)}


def _standing_still() -> EnsembleWorldModel:
    """Every weight zero: the model predicts no change, so it imagines the start."""
    config = EnsembleWorldModelConfig(obs_dim=4, action_dim=2, members=2, hidden_dim=4, layers=1)
    model = EnsembleWorldModel.create(config, fit_scales(CASES), seed=0)
    with torch.no_grad():
        for parameter in model.network.parameters():
            parameter.zero_()
    return model


def test_a_model_that_imagines_no_motion_is_wrong_exactly_where_the_mass_crosses() -> None:
    comparisons = replay_comparisons(_standing_still(), CASES, _windows, np.random.default_rng(0))
    (result,) = score(comparisons, SideNarratorForTests())
    assert result.narration.agreement == 0.5
    assert result.narration.confusion == {
        "left -> left": 1,
        "left -> right": 1,
        "right -> left": 1,
        "right -> right": 1,
    }


def test_a_trained_model_narrates_every_case_like_reality(tmp_path: Path) -> None:
    config = EnsembleWorldModelConfig(obs_dim=4, action_dim=2, members=3, hidden_dim=32, layers=2)
    train_config = TrainConfig(
        steps=300, batch_size=16, learning_rate=3e-3, warmup_steps=10, checkpoint_every=300
    )
    training = point_mass(24, 30, seed=0)
    model, _ = train_ensemble_world_model(training, config, train_config, 8, tmp_path)
    comparisons = replay_comparisons(model, CASES, _windows, np.random.default_rng(0))
    (result,) = score(comparisons, SideNarratorForTests())
    assert result.cases == 4
    assert result.narration.agreement == 1.0
    assert result.narration.confusion == {"left -> left": 2, "right -> right": 2}
