"""Narration-benchmark results as ``ups bench narration`` writes them, for the tests of what
reads them (``ups.bench.compare`` and ``ups bench compare``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

CATEGORIES = ("straightforward", "ambiguous", "incapable")


def results(task: str, verifier: str, coverage: float, size: float) -> dict[str, Any]:
    """A narration result with every method's coverage / episode set size set to the given
    values in the straightforward category and 0.5 / 3.0 elsewhere (the per-query mean, 9.0,
    is not what the table shows)."""

    def cell(category: str) -> dict[str, float]:
        first = category == "straightforward"
        return {
            "coverage": coverage if first else 0.5,
            "clarification_rate": 0.25,
            "mean_set_size": 9.0,
            "episode_set_size": size if first else 3.0,
        }

    return {
        "config": {"task": task, "epsilon": 0.15},
        "verifier": verifier,
        "qhat": {"APS": 1.0, "CP": 0.7},
        "composition": {
            "calibration": {"n": 80, "unscorable": 2},
            "test": {"n": 40, "unscorable": 1},
        },
        "informativeness": {"true_mass_over_uniform": 0.4321},
        "metrics": {
            method: {c: cell(c) for c in ("overall", *CATEGORIES)}
            for method in ("Simple Set", "APS", "CP", "Forewarn")
        },
    }


def write(path: Path, data: dict[str, Any]) -> None:
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps(data))
