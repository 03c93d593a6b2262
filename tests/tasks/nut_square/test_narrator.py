from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ups.imagine.protocols import ImaginedOutcome, Narration, Narrator
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import ScriptedExpert, complete_phase
from ups.tasks.nut_square.narrator import NutSquareNarrator
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS, Mode, first_grasp_boundary

GRASPED = Narration("The robot grasps the nut by its handle and lifts it.", "grasp")
MISSED = Narration("The robot fails to grasp the nut.", "miss")
LEFT = Narration("The robot places the nut on the peg with its handle facing left.", "left")
RIGHT = Narration("The robot places the nut on the peg with its handle facing right.", "right")
DROPPED = Narration("The robot drops the nut next to the peg.", "drop")


def _outcome(observations: list[np.ndarray] | np.ndarray) -> ImaginedOutcome:
    obs = np.asarray(observations)
    return ImaginedOutcome(observations=obs, actions=np.zeros((len(obs), 7)))


def test_is_a_narrator() -> None:
    assert isinstance(NutSquareNarrator(), Narrator)


@pytest.mark.parametrize(("mode", "sentence"), [("left", LEFT), ("right", RIGHT)])
def test_expert_phases_are_narrated(
    expert_rollouts: dict[tuple[Mode, int], Any], mode: Mode, sentence: str
) -> None:
    narrator = NutSquareNarrator()
    for seed in (0, 1):
        low_dim = expert_rollouts[(mode, seed)].low_dim
        boundary = first_grasp_boundary(low_dim)
        assert boundary is not None
        assert narrator.narrate(_outcome(low_dim[: boundary + 1]), "grasp") == GRASPED
        assert narrator.narrate(_outcome(low_dim[boundary:]), "place") == sentence
        # At the start nothing is grasped, nothing placed.
        assert narrator.narrate(_outcome(low_dim[:5]), "grasp") == MISSED
        assert narrator.narrate(_outcome(low_dim[:5]), "place") == DROPPED


def test_world_model_noise_does_not_change_the_sentence(
    expert_rollouts: dict[tuple[Mode, int], Any],
) -> None:
    narrator = NutSquareNarrator()
    rng = np.random.default_rng(0)
    for (mode, _), rollout in expert_rollouts.items():
        low_dim = rollout.low_dim
        expected = LEFT if mode == "left" else RIGHT
        for _ in range(20):
            noisy = low_dim[-10:] + rng.normal(0.0, 0.004, size=(10, low_dim.shape[1]))
            assert narrator.narrate(_outcome(noisy), "place") == expected
        # One wildly wrong decoded frame among the last three is outvoted.
        corrupted = low_dim[-10:].copy()
        corrupted[-1] += 0.5
        assert narrator.narrate(_outcome(corrupted), "place") == expected


def test_a_nut_dropped_beside_the_peg(env: NutSquareEnv) -> None:
    env.reset(seed=2)
    grasp = complete_phase(env, "left")
    assert grasp.completed
    observations = [grasp.observations[-1].low_dim]
    # Carry the nut towards the table's side, away from the peg, open the fingers.
    for t in range(60):
        action = np.array([0.3, -0.6, 0.0, 0.0, 0.0, 0.0, 1.0 if t < 30 else -1.0])
        obs, *_ = env.step(action)
        observations.append(obs.low_dim)
    narrator = NutSquareNarrator()
    assert narrator.narrate(_outcome(observations), "place") == DROPPED


def test_a_grasp_that_never_closes_is_a_miss(env: NutSquareEnv) -> None:
    obs, _ = env.reset(seed=0)
    expert = ScriptedExpert("right")
    observations = [obs.low_dim]
    for _ in range(PHASE_HORIZONS["grasp"]):
        action = expert.act(obs)
        action[6] = -1.0  # the fingers never close
        obs, *_ = env.step(action)
        observations.append(obs.low_dim)
    assert NutSquareNarrator().narrate(_outcome(observations), "grasp") == MISSED


def test_bad_requests_are_refused() -> None:
    narrator = NutSquareNarrator()
    with pytest.raises(ValueError, match="phases"):
        narrator.narrate(_outcome(np.zeros((3, 28))), "carry")
    with pytest.raises(ValueError, match="shape"):
        narrator.narrate(_outcome(np.zeros((3, 27))), "grasp")
    with pytest.raises(ValueError, match="window"):
        NutSquareNarrator(window=0)
