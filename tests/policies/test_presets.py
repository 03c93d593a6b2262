import pytest

from ups.policies.presets import NUT_SQUARE_POLICY, NUT_SQUARE_POLICY_TRAINING, with_overrides
from ups.tasks.nut_square.layout import OBS_DIM


def test_overrides_replace_nested_fields_and_keep_the_rest() -> None:
    changed = with_overrides(
        NUT_SQUARE_POLICY, {"inference_steps": 4, "denoiser": {"mlp_hidden": [64, 64]}}
    )
    assert changed.inference_steps == 4
    assert changed.denoiser.mlp_hidden == (64, 64)
    assert changed.denoiser.kind == NUT_SQUARE_POLICY.denoiser.kind
    assert changed.obs_dim == OBS_DIM == NUT_SQUARE_POLICY.obs_dim
    assert with_overrides(NUT_SQUARE_POLICY_TRAINING, {"ema": {"power": 0.5}}).ema.power == 0.5


def test_unknown_field_is_named() -> None:
    with pytest.raises(KeyError, match="no field 'stepz'"):
        with_overrides(NUT_SQUARE_POLICY_TRAINING, {"stepz": 3})
