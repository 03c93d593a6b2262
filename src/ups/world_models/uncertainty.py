"""World-model uncertainty in the verifier's terms: do the ensemble's members narrate alike?

The conformal guarantee holds for the narrations the verifier reads; when the imagined
narration of a plan is wrong, a correct verifier still covers the wrong outcome. An ensemble
gives two estimates of when that happens, both measured against real outcomes here:

- the members' spread accumulated over the imagination (:attr:`EnsembleState.disagreement`);
- the members' own narrations (:meth:`EnsembleWorldModel.imagine_members`): a plan whose
  members end in different outcomes could be offered to the verifier as each of them, so that
  the option set covers the real outcome whenever any member imagined it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Narrator, Observation
from ups.world_models.ensemble import EnsembleWorldModel
from ups.world_models.fidelity import narrated_key


def auroc(scores: Sequence[float], positives: Sequence[bool]) -> float:
    """Probability that a positive case scores above a negative one (ties count half).

    NaN when either class is empty: nothing to separate.
    """
    score = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positives, dtype=bool)
    pos, neg = score[positive], score[~positive]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    above = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(above / (len(pos) * len(neg)))


@dataclass(frozen=True)
class UncertainCase:
    """One plan: its real outcome, its imagined one, and what the members say about it."""

    phase: str
    real: str
    imagined: str
    members: tuple[str, ...]
    spread: float

    @property
    def wrong(self) -> bool:
        return self.real != self.imagined

    @property
    def members_disagree(self) -> bool:
        return len(set(self.members) | {self.imagined}) > 1

    @property
    def covered_by_members(self) -> bool:
        return self.real in set(self.members) | {self.imagined}


def member_narrations(
    model: EnsembleWorldModel,
    history: list[Observation],
    actions: npt.NDArray[np.floating[Any]],
    narrator: Narrator,
    phase: str,
) -> tuple[list[tuple[str, ...]], npt.NDArray[np.float32]]:
    """Per plan of ``actions`` ``(K, T, A)``: each member's outcome key, and the mean's spread."""
    state = model.start(history, len(actions))
    final, _ = model.imagine(state, actions, np.random.default_rng(0))
    rollouts = model.imagine_members(state, actions)
    keys = [
        tuple(narrated_key(narrator, member, actions[plan], phase) for member in rollouts[:, plan])
        for plan in range(len(actions))
    ]
    return keys, final.disagreement.numpy()


@dataclass(frozen=True)
class UncertaintySummary:
    phase: str
    cases: int
    error_rate: float
    """Imagined narration differs from the real one."""
    spread_auroc: float
    """How well the members' spread ranks wrong narrations above right ones."""
    split_auroc: float
    """The same for "the members narrate differently" (a yes/no score)."""
    coverage: float
    """Real outcome = the imagined one."""
    coverage_split: float
    """Real outcome among the imagined one and the members' ones."""
    options_per_plan: float
    """Distinct outcomes per plan after splitting (1.0 = never split)."""

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def summarise(cases: Sequence[UncertainCase]) -> list[UncertaintySummary]:
    by_phase: dict[str, list[UncertainCase]] = {}
    for case in cases:
        by_phase.setdefault(case.phase, []).append(case)
    summaries = []
    for phase, group in by_phase.items():
        wrong = [c.wrong for c in group]
        summaries.append(
            UncertaintySummary(
                phase=phase,
                cases=len(group),
                error_rate=float(np.mean(wrong)),
                spread_auroc=auroc([c.spread for c in group], wrong),
                split_auroc=auroc([float(c.members_disagree) for c in group], wrong),
                coverage=float(np.mean([not w for w in wrong])),
                coverage_split=float(np.mean([c.covered_by_members for c in group])),
                options_per_plan=float(
                    np.mean([len(set(c.members) | {c.imagined}) for c in group])
                ),
            )
        )
    return summaries
