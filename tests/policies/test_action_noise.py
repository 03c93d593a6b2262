"""Action noise refuses settings that are not a noise: a negative spread or empty bounds."""

from __future__ import annotations

import pytest

from ups.policies.action_noise import ActionNoise


@pytest.mark.parametrize(
    ("std", "low", "high", "message"),
    [(-0.1, -1.0, 1.0, "standard deviation"), (0.1, 1.0, 1.0, "low < high")],
)
def test_action_noise_refuses_a_negative_std_and_empty_bounds(
    std: float, low: float, high: float, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        ActionNoise(std, low=low, high=high)
