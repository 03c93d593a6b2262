from __future__ import annotations

from pathlib import Path

import pytest

from learn.synthetic import TINY, records
from ups.learn.training import Corrections, train_corrections


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Corrections, Path]:
    """A residual and gate trained once on the synthetic records (24 x 60 steps)."""
    out = tmp_path_factory.mktemp("learned")
    return train_corrections(records(24, 60, seed=0), TINY, out), out
