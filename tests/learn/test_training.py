"""The residual and the gate learn a known correction (real training, tiny networks)."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from learn.synthetic import GATE_AT, TINY, correction, intervened, records, steps
from ups.learn.data import CorrectionData
from ups.learn.models import MANIFEST_FILE, WEIGHTS_FILE, GatingClassifier, ResidualPolicy
from ups.learn.training import (
    CURVES_FILE,
    GATE_DIR,
    RESIDUAL_DIR,
    Corrections,
    load_corrections,
    train_corrections,
)
from ups.steer.interventions import InterventionRecord


def test_the_residual_recovers_the_correction_on_fresh_states(
    trained: tuple[Corrections, Path],
) -> None:
    corrections, _ = trained
    obs, base = steps(400, np.random.default_rng(99))
    flagged = intervened(obs)
    expected = correction(obs[flagged])
    predicted = corrections.residual.predict(obs[flagged], base[flagged])
    rmse = float(np.sqrt(np.mean((predicted - expected) ** 2)))
    # the correction's own spread is about 0.2 per dimension; the zero correction misses by 0.3
    assert rmse < 0.05


def test_the_gate_recovers_where_the_human_takes_over(trained: tuple[Corrections, Path]) -> None:
    corrections, _ = trained
    obs, base = steps(400, np.random.default_rng(98))
    fired = corrections.gate.fires(obs, base)
    assert np.mean(fired == intervened(obs)) > 0.95


def test_the_saved_models_carry_their_data_and_metrics(trained: tuple[Corrections, Path]) -> None:
    corrections, out = trained
    data = CorrectionData.from_records(records(24, 60, seed=0))
    for name in (RESIDUAL_DIR, GATE_DIR):
        manifest = corrections.manifests[name]
        assert manifest["kind"] == {"residual": "residual", "gate": "gate"}[name]
        assert manifest["data"]["sha256"] == data.sha256()
        assert manifest["data"]["intervention_steps"] == int(data.flags.sum())
        assert manifest["split"]["validation_records"] == 5  # round(0.2 x 24)
        assert manifest["result"]["best_step"] <= TINY.iterations
    assert corrections.manifests[RESIDUAL_DIR]["validation_metrics"]["explained"] > 0.9
    assert corrections.manifests[GATE_DIR]["validation_metrics"]["auroc"] > 0.98
    assert (out / CURVES_FILE).stat().st_size > 0
    loaded = load_corrections(out)
    obs, base = steps(5, np.random.default_rng(1))
    np.testing.assert_array_equal(
        loaded.residual.predict(obs, base), corrections.residual.predict(obs, base)
    )
    with pytest.raises(ValueError, match="not a gate"):
        GatingClassifier.load(out / RESIDUAL_DIR)


def test_training_is_deterministic_given_the_seed(tmp_path: Path) -> None:
    short = replace(TINY, iterations=60, validate_every=20)
    data = records(6, 30, seed=4)

    def digest(out: Path) -> str:
        train_corrections(data, short, out)
        return hashlib.sha256((out / RESIDUAL_DIR / WEIGHTS_FILE).read_bytes()).hexdigest()

    reference = digest(tmp_path / "a")
    assert digest(tmp_path / "b") == reference
    assert digest(tmp_path / "a") == reference  # a rerun loads what is there
    other = train_corrections(data, replace(short, training_seed=1), tmp_path / "c")
    assert isinstance(other.residual, ResidualPolicy)
    assert (
        hashlib.sha256((tmp_path / "c" / RESIDUAL_DIR / WEIGHTS_FILE).read_bytes()).hexdigest()
        != reference
    )


def test_a_correction_that_does_not_carry_over_to_held_out_records_is_not_applied(
    tmp_path: Path,
) -> None:
    # the held-out records' human corrects by the opposite of the training records' human:
    # every step of training moves the residual away from them, so it must stay at zero
    learned = records(10, 30, seed=5)
    _, validation = CorrectionData.from_records(learned).split(
        TINY.validation_fraction, TINY.training_seed
    )
    held_out = {int(g) for g in np.unique(validation.groups)}
    contradicted = [
        replace(r, human_actions=r.base_actions - (r.human_actions - r.base_actions))
        if i in held_out
        else r
        for i, r in enumerate(learned)
    ]
    corrections = train_corrections(contradicted, replace(TINY, iterations=400), tmp_path)
    assert corrections.manifests[RESIDUAL_DIR]["result"]["best_step"] == 0
    obs, base = steps(100, np.random.default_rng(7))
    np.testing.assert_array_equal(corrections.residual.predict(obs, base), 0.0)
    # the gate's labels were not contradicted: it did learn
    assert corrections.manifests[GATE_DIR]["result"]["best_step"] > 0


def test_a_folder_trained_on_other_data_is_not_reused(tmp_path: Path) -> None:
    short = replace(TINY, iterations=20, validate_every=10)
    train_corrections(records(4, 20, seed=0), short, tmp_path)
    assert (tmp_path / RESIDUAL_DIR / MANIFEST_FILE).is_file()
    with pytest.raises(ValueError, match="other intervention data"):
        train_corrections(records(4, 20, seed=1), short, tmp_path)


def test_data_that_cannot_teach_the_gate_is_refused_before_training(tmp_path: Path) -> None:
    every_step = [replace(r, flags=np.ones_like(r.flags)) for r in records(4, 10, seed=0)]
    with pytest.raises(ValueError, match="the gate needs steps where a person"):
        train_corrections(every_step, TINY, tmp_path)
    # the robot's own steps come only from phases nobody watched: not a decision either
    unasked = [replace(r, flags=np.zeros_like(r.flags), monitored=False) for r in every_step]
    with pytest.raises(ValueError, match="every monitored step of the records is an"):
        train_corrections(every_step + unasked, TINY, tmp_path)
    assert not any(tmp_path.iterdir())


def test_the_gate_does_not_learn_from_phases_nobody_watched(tmp_path: Path) -> None:
    # phases the robot ran unasked in a corner where the person would have stepped in (first
    # coordinate above GATE_AT, second above 0.5), recorded with clear flags: the default gate
    # ignores them; one that learns from them too (the paper's) outweighs the watched
    # positives there (64 of them, times the positive weight 1024 / 256 = 4, against 640)
    watched = records(16, 40, seed=2)
    rng = np.random.default_rng(3)
    unasked = []
    for i in range(16):
        obs, base = steps(40, rng)
        obs[:, 0] = rng.uniform(GATE_AT, 1.0, 40)
        obs[:, 1] = rng.uniform(0.5, 1.0, 40)
        record = InterventionRecord(f"unasked/{i:03d}", "p", obs, base, base, np.zeros(40, bool))
        unasked.append(replace(record, monitored=False))
    fresh, base = steps(4000, np.random.default_rng(97))
    corner = intervened(fresh) & (fresh[:, 1] > 0.5)

    def recall(unmonitored: bool, out: Path) -> float:
        config = replace(TINY, iterations=600, gate_unmonitored=unmonitored)
        gate = train_corrections(watched + unasked, config, out).gate
        return float(np.mean(gate.fires(fresh[corner], base[corner])))

    assert recall(False, tmp_path / "monitored") > 0.9
    assert recall(True, tmp_path / "all") < 0.5
