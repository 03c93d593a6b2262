from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from learn.synthetic import records
from ups.learn.data import CorrectionData, load_records
from ups.steer.interventions import InterventionRecord


def _record(name: str, length: int, flagged: bool, value: float = 0.0) -> InterventionRecord:
    return InterventionRecord(
        name,
        "phase",
        np.full((length, 2), value),
        np.zeros((length, 1)),
        np.full((length, 1), 1.0 if flagged else 0.0),
        np.full(length, flagged),
    )


def test_records_are_flattened_with_their_origin_and_the_human_correction() -> None:
    data = CorrectionData.from_records([_record("a", 2, True), _record("b", 3, False)])
    assert len(data) == 5 and data.obs_dim == 2 and data.action_dim == 1
    assert data.groups.tolist() == [0, 0, 1, 1, 1]
    assert data.flags.tolist() == [True, True, False, False, False]
    assert data.deltas[:, 0].tolist() == [1.0, 1.0, 0.0, 0.0, 0.0]


def test_the_split_keeps_records_whole_and_holds_out_both_kinds() -> None:
    recs = [_record(f"i{n}", 4, True, n) for n in range(5)]
    recs += [_record(f"r{n}", 4, False, 10 + n) for n in range(5)]
    training, validation = CorrectionData.from_records(recs).split(0.2, seed=3)
    assert len(training) + len(validation) == 40
    # one of each kind held out (round(0.2 x 5)), every record on one side only
    assert validation.n_records == 2 and validation.flags.sum() == 4
    assert not set(training.observations[:, 0]) & set(validation.observations[:, 0])
    again = CorrectionData.from_records(recs).split(0.2, seed=3)[1]
    np.testing.assert_array_equal(again.observations, validation.observations)


def test_a_split_without_two_intervened_records_is_refused() -> None:
    data = CorrectionData.from_records([_record("a", 3, True), _record("b", 3, False)])
    with pytest.raises(ValueError, match="at least 2 records with interventions"):
        data.split(0.2, seed=0)


def test_records_of_different_sizes_are_refused() -> None:
    other = InterventionRecord(
        "c", "phase", np.zeros((2, 5)), np.zeros((2, 1)), np.zeros((2, 1)), np.ones(2, bool)
    )
    with pytest.raises(ValueError, match="different tasks"):
        CorrectionData.from_records([_record("a", 2, True), other])


def test_the_fingerprint_follows_the_data() -> None:
    a = CorrectionData.from_records(records(3, 10, seed=0))
    assert a.sha256() == CorrectionData.from_records(records(3, 10, seed=0)).sha256()
    assert a.sha256() != CorrectionData.from_records(records(3, 10, seed=1)).sha256()


def test_records_load_in_path_order_and_a_folder_without_any_is_an_error(tmp_path: Path) -> None:
    for i, record in enumerate(records(3, 5, seed=0)):
        record.save(tmp_path / "run" / f"{2 - i}.npz")
    loaded = load_records(tmp_path)
    assert [r.execution_id for r in loaded] == ["run/002", "run/001", "run/000"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"holds no intervention records \(\*\.npz\)"):
        load_records(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        load_records(tmp_path / "missing")
