"""Real components for the steering-loop tests: the simulator, the shipped models, the narrator."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from ups import tasks
from ups.steer.config import ProposerConfig
from ups.steer.factory import SteeringParts, make_parts


@pytest.fixture(scope="session")
def nut_square() -> Iterator[SteeringParts]:
    # Short phases keep the tests fast; what a decision does does not depend on the horizon.
    proposer = ProposerConfig(k=3, horizons=(("grasp", 48), ("place", 64)), oracle=False)
    parts = make_parts(proposer, tasks.get("nut_square"))
    parts.env.teleop_max_steps = 250  # type: ignore[attr-defined]
    yield parts
    parts.env.env.close()  # type: ignore[attr-defined]
