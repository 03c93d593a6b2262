from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ups.tasks.nut_square.env import NutSquareEnv, image_key
from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.render import OutcomeRenderer, render_outcome


def test_a_rendered_observation_looks_like_the_real_scene() -> None:
    """Posing the scene from the 28 numbers alone reproduces the simulator's own frame."""
    real = NutSquareEnv(cameras=True)
    obs, _ = real.reset(seed=3)
    expert = ScriptedExpert("right")
    frames: list[Any] = []
    for t in range(140):
        obs, *_ = real.step(expert.act(obs))
        if t in (60, 139):  # carrying the nut; then lowering or placing it
            frames.append(obs)
    renderer = OutcomeRenderer(size=84)
    for frame_obs in frames:
        picture = renderer.render(frame_obs.low_dim)
        assert picture.shape == (84, 84, 3) and picture.dtype == np.uint8
        reference = frame_obs.images[image_key("agentview")].astype(float)
        assert np.abs(picture.astype(float) - reference).mean() < 3.0
        # The arm was posed by IK: its grip site is where the vector says.
        posed = renderer._env.low_dim()
        np.testing.assert_allclose(
            obs_field(posed, "eef_pos"), obs_field(frame_obs.low_dim, "eef_pos"), atol=1e-3
        )
    # A different nut pose gives a visibly different picture.
    moved = frames[0].low_dim.copy()
    moved[11:13] += 0.1
    assert (
        np.abs(renderer.render(moved).astype(float) - renderer.render(frames[0].low_dim)).mean()
        > 0.5
    )
    with pytest.raises(ValueError, match="draws 84px"):
        render_outcome(moved, size=128, renderer=renderer)
    renderer.close()
    real.close()
