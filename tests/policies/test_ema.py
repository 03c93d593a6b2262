import pytest
import torch
from torch import nn

from ups.policies.ema import Ema, EmaConfig, ema_decay


def test_decay_schedule_matches_formula() -> None:
    config = EmaConfig(power=0.75, inv_gamma=1.0, max_decay=0.9999)
    assert ema_decay(config, 0) == 0.0
    assert ema_decay(config, 1) == pytest.approx(1 - 2**-0.75)
    assert ema_decay(config, 15) == pytest.approx(1 - 16**-0.75)
    assert ema_decay(config, 10**9) == 0.9999


def test_update_is_the_weighted_average() -> None:
    model = nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        model.weight.fill_(2.0)
    ema = Ema(model, EmaConfig(power=1.0, inv_gamma=1.0))
    with torch.no_grad():
        model.weight.fill_(4.0)
    ema.update(model)  # decay 0: copies the current weights
    assert ema.model.weight.item() == pytest.approx(4.0)
    with torch.no_grad():
        model.weight.fill_(10.0)
    ema.update(model)  # decay 1 - 1/2 = 0.5
    assert ema.model.weight.item() == pytest.approx(0.5 * 4.0 + 0.5 * 10.0)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)  # decay 1 - 1/3
    assert ema.model.weight.item() == pytest.approx((2 / 3) * 7.0 + (1 / 3) * 1.0)
    assert ema.updates == 3
    assert not ema.model.weight.requires_grad
