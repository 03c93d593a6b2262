import numpy as np
import pytest
import torch

from ups.policies.normalizer import MinMaxNormalizer


def test_fitted_data_spans_minus_one_to_one_and_round_trips() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(200, 3)) * np.array([0.01, 5.0, 100.0]) + np.array([1.0, -2.0, 3.0])
    normalizer = MinMaxNormalizer.fit(data)
    scaled = normalizer.normalize(data)
    np.testing.assert_allclose(scaled.min(axis=0), -1.0, atol=1e-5)
    np.testing.assert_allclose(scaled.max(axis=0), 1.0, atol=1e-5)
    np.testing.assert_allclose(normalizer.unnormalize(scaled), data, rtol=1e-5, atol=1e-5)


def test_constant_dimension_is_centred_not_blown_up() -> None:
    data = np.stack([np.linspace(0.0, 2.0, 5), np.full(5, 7.0)], axis=1)
    normalizer = MinMaxNormalizer.fit(data)
    scaled = normalizer.normalize(data + np.array([0.0, 0.5]))
    np.testing.assert_allclose(scaled[:, 0], [-1.0, -0.5, 0.0, 0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(scaled[:, 1], 0.5, atol=1e-6)


def test_fitting_about_zero_keeps_zero_at_zero_whatever_the_signs() -> None:
    data = np.array([[0.1, -4.0, 0.0], [0.5, 2.0, 0.0], [0.3, -1.0, 0.0]])
    normalizer = MinMaxNormalizer.fit_about_zero(data)
    np.testing.assert_allclose(normalizer.scale, [2.0, 0.25, 1.0])
    np.testing.assert_array_equal(normalizer.normalize(np.zeros((1, 3))), 0.0)
    np.testing.assert_allclose(
        normalizer.normalize(data)[:, :2], [[0.2, -1.0], [1.0, 0.5], [0.6, -0.25]]
    )


def test_torch_and_numpy_paths_agree_and_tensors_round_trip() -> None:
    data = np.random.default_rng(1).uniform(-3, 3, size=(50, 4))
    normalizer = MinMaxNormalizer.fit(data)
    via_torch = normalizer.normalize_torch(torch.from_numpy(data.astype(np.float32))).numpy()
    np.testing.assert_allclose(via_torch, normalizer.normalize(data), atol=1e-6)
    restored = MinMaxNormalizer.from_tensors(normalizer.tensors("obs"), "obs")
    np.testing.assert_array_equal(restored.scale, normalizer.scale)
    np.testing.assert_array_equal(restored.offset, normalizer.offset)


def test_wrong_width_and_bad_data_are_rejected() -> None:
    normalizer = MinMaxNormalizer.fit(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="size 2"):
        normalizer.normalize(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="NaN"):
        MinMaxNormalizer.fit(np.array([[np.nan, 1.0]]))
