"""The state narrator of the square-nut task: an outcome's observations -> one template sentence.

It speaks exactly the sentences of :mod:`ups.tasks.nut_square.templates` and reports each
outcome's key with it, so episodes narrated here and in the narration-level benchmark look alike
to the verifier and can be labelled by key.

Decisions are taken on the *end* of the phase, because that is what the phase achieved: the
component-wise median of the last ``window`` observations (default 3), so that one badly decoded
frame of a learned world model cannot flip the sentence. On that summary:

- grasp phase: "grasps ... and lifts it" iff the nut is held by its handle (grip site within
  3.5 cm of the handle) and lifted (centre at least 3 cm above its resting height); otherwise
  "fails to grasp".
- place phase: the nut is on the peg iff its centre is within 3 cm of the peg axis and at most
  2 cm above its seated height; then "left"/"right" by the sign of the handle's y component
  (:mod:`ups.tasks.nut_square.outcomes`); otherwise "drops the nut next to the peg". Whether the
  fingers have already let go is not asked: an imagined placement is judged by the nut's pose.

The margins (centimetres around values that differ by 4-15 cm between outcomes) are what make
the narration robust to world-model noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import ImaginedOutcome, Narration
from ups.tasks.nut_square.layout import OBS_DIM
from ups.tasks.nut_square.outcomes import grasp_succeeded, place_outcome
from ups.tasks.nut_square.templates import OUTCOMES, PHASES


def phase_summary(
    observations: npt.NDArray[np.floating[Any]], window: int = 3
) -> npt.NDArray[np.float64]:
    """The observation a phase is judged on: median of its last ``window`` observations."""
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM or len(obs) == 0:
        raise ValueError(
            f"a nut_square outcome has observations of shape (T>=1, {OBS_DIM}), got {obs.shape}"
        )
    return np.asarray(np.median(obs[-window:], axis=0))


def outcome_key(observations: npt.NDArray[np.floating[Any]], phase: str, window: int = 3) -> str:
    """Key of the template outcome (``grasp``/``miss``, ``left``/``right``/``drop``)."""
    final = phase_summary(observations, window)
    if phase == "grasp":
        return "grasp" if grasp_succeeded(final) else "miss"
    if phase == "place":
        placed = place_outcome(final, require_release=False)
        return "drop" if placed == "failure" else placed
    raise ValueError(f"nut_square has phases {PHASES}, got {phase!r}")


class NutSquareNarrator:
    """:class:`~ups.imagine.protocols.Narrator` for low-dimensional nut_square outcomes."""

    def __init__(self, window: int = 3) -> None:
        if window < 1:
            raise ValueError(f"window must be at least 1 observation, got {window}")
        self.window = window

    def narrate(self, outcome: ImaginedOutcome, phase: str) -> Narration:
        key = outcome_key(outcome.observations, phase, self.window)
        return Narration(OUTCOMES.phase(phase).outcome(key).text, key)
