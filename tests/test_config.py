"""Configuration overrides and the settings checks every configuration uses."""

import pytest

from ups.config import SettingError, all_of, at_least, one_of, open_unit, with_overrides
from ups.tasks.nut_square.layout import OBS_DIM
from ups.tasks.nut_square.presets import POLICY, POLICY_TRAINING


def test_overrides_replace_nested_fields_and_keep_the_rest() -> None:
    changed = with_overrides(POLICY, {"inference_steps": 4, "denoiser": {"mlp_hidden": [64, 64]}})
    assert changed.inference_steps == 4
    assert changed.denoiser.mlp_hidden == (64, 64)
    assert changed.denoiser.kind == POLICY.denoiser.kind
    assert changed.obs_dim == OBS_DIM == POLICY.obs_dim
    assert with_overrides(POLICY_TRAINING, {"ema": {"power": 0.5}}).ema.power == 0.5


def test_unknown_field_is_named() -> None:
    with pytest.raises(KeyError, match="no field 'stepz'"):
        with_overrides(POLICY_TRAINING, {"stepz": 3})


def test_setting_errors_name_the_setting_the_value_and_what_is_allowed() -> None:
    with pytest.raises(SettingError, match=r"^k = 0: must be at least 1$") as caught:
        at_least("k", 0, 1)
    assert (caught.value.setting, caught.value.value) == ("k", 0)
    for bad in (0.0, 1.0, 1.5, -0.1, float("nan")):
        with pytest.raises(SettingError, match="strictly between 0 and 1"):
            open_unit("epsilon", bad)
    open_unit("epsilon", 0.15)
    with pytest.raises(SettingError, match="must be one of ups, knowno"):
        one_of("rule", "kno", ("ups", "knowno"))
    with pytest.raises(SettingError, match="non-empty list of a, b"):
        all_of("methods", ("a", "c"), ("a", "b"))
    with pytest.raises(SettingError, match="non-empty list"):
        all_of("methods", (), ("a", "b"))
