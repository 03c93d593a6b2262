"""Fixtures for the conformal tests."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from ups.conformal import EpisodeBatch
from ups.conformal.synthetic import synthetic_batch

SyntheticFactory = Callable[..., EpisodeBatch]


@pytest.fixture
def make_synthetic() -> SyntheticFactory:
    return synthetic_batch
