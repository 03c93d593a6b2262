"""Real components for the steering-loop tests: the simulator, the shipped models, the narrator."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from ups.imagine.protocols import Policy, WorldModel
from ups.policies.diffusion import load_shipped_policy
from ups.tasks.nut_square.narrator import NutSquareNarrator
from ups.tasks.nut_square.steering import NutSquareSteeringEnv
from ups.world_models.latent import load_shipped_world_model


@dataclass
class NutSquareParts:
    env: NutSquareSteeringEnv
    policy: Policy
    world_model: WorldModel
    narrator: NutSquareNarrator


@pytest.fixture(scope="session")
def nut_square() -> Iterator[NutSquareParts]:
    # Short phases keep the tests fast; what a decision does does not depend on the horizon.
    env = NutSquareSteeringEnv(horizons={"grasp": 48, "place": 64}, teleop_max_steps=250)
    yield NutSquareParts(
        env, load_shipped_policy(), load_shipped_world_model(), NutSquareNarrator()
    )
    env.env.close()
