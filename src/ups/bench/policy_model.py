"""A statistical stand-in for the base policy's outcome distribution, per task phase.

The narration-level benchmark needs K narrated samples per phase without a simulator. Each
episode draws its own outcome probabilities from a Dirichlet around the policy's average mode
mix, then K outcomes from them: some episodes (initial states) favour one mode so strongly that
the other never appears, which is exactly how the paper's "incapable" scenarios arise. The
Dirichlet concentration is solved from the incapability rate the paper reports, so the defaults
reproduce its dataset composition (e.g. 9/40 placing failures in simulation calibration).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ups.outcomes import ANY_INTENT, TaskOutcomes
from ups.tasks.base import IncapabilityTarget, Task


def prob_outcome_absent(weight: float, concentration: float, k: int) -> float:
    """P(no sample of an outcome among k), its probability ~ Beta(c w, c (1 - w)).

    E[(1 - theta)^k] for theta ~ Beta(a, c - a) is Gamma(c) Gamma(c - a + k) /
    (Gamma(c - a) Gamma(c + k)); computed in log space for stability.
    """
    a = concentration * weight
    c = concentration
    return math.exp(
        math.lgamma(c) + math.lgamma(c - a + k) - math.lgamma(c - a) - math.lgamma(c + k)
    )


def concentration_for_absence(weight: float, rate: float, k: int) -> float:
    """The Dirichlet concentration at which an outcome of mean weight ``weight`` is missing
    from k samples with probability ``rate``.

    Absence probability decreases monotonically with concentration (from 1 - weight at c -> 0
    to (1 - weight)^k at c -> inf), so bisection in log c finds the unique solution.
    """
    floor, ceiling = (1 - weight) ** k, 1 - weight
    if not floor < rate < ceiling:
        raise ValueError(
            f"an outcome of mean weight {weight} is absent from {k} samples with probability "
            f"between {floor:.3g} and {ceiling:.3g}; {rate} cannot be reached"
        )
    low, high = math.log(1e-4), math.log(1e6)
    for _ in range(200):
        middle = (low + high) / 2
        if prob_outcome_absent(weight, math.exp(middle), k) > rate:
            low = middle
        else:
            high = middle
    return math.exp((low + high) / 2)


@dataclass(frozen=True)
class PhaseModel:
    """Average outcome mix of one phase and how much it varies between initial states."""

    weights: Mapping[str, float]
    concentration: float

    def __post_init__(self) -> None:
        if self.concentration <= 0:
            raise ValueError(f"concentration must be positive, got {self.concentration}")
        if any(w <= 0 for w in self.weights.values()):
            raise ValueError(f"outcome weights must be positive, got {dict(self.weights)}")

    def sample(self, k: int, rng: np.random.Generator) -> list[str]:
        keys = list(self.weights)
        mean = np.array([self.weights[key] for key in keys], dtype=np.float64)
        theta = rng.dirichlet(self.concentration * mean / mean.sum())
        return [keys[i] for i in rng.choice(len(keys), size=k, p=theta)]


@dataclass(frozen=True)
class PolicyModel:
    """Outcome model of every phase of a task."""

    outcomes: TaskOutcomes
    phases: Mapping[str, PhaseModel] = field(hash=False)

    def __post_init__(self) -> None:
        expected = list(self.outcomes.names)
        if list(self.phases) != expected:
            raise ValueError(f"the task has phases {expected}, got {list(self.phases)}")
        for templates in self.outcomes:
            keys = {o.key for o in templates.outcomes}
            if set(self.phases[templates.phase].weights) != keys:
                raise ValueError(f"phase {templates.phase} needs weights for {sorted(keys)}")


def policy_model_for(
    outcomes: TaskOutcomes, targets: Mapping[str, IncapabilityTarget], k: int = 10
) -> PolicyModel:
    """A policy model whose phases miss a straightforward intent at the target rates.

    Modes are symmetric: each intent's success outcome gets ``success_weight`` and the failure
    outcome the rest.
    """
    phases: dict[str, PhaseModel] = {}
    for templates in outcomes:
        target = targets[templates.phase]
        successes = [o for o in templates.outcomes if not o.is_failure]
        failures = [o for o in templates.outcomes if o.is_failure]
        neutral = any(o.achieves == ANY_INTENT for o in successes)
        total_success = target.success_weight * (1 if neutral else len(successes))
        if total_success >= 1:
            raise ValueError(f"success weights of phase {templates.phase} leave no failures")
        weights = {o.key: target.success_weight for o in successes}
        weights.update({o.key: (1 - total_success) / len(failures) for o in failures})
        concentration = concentration_for_absence(target.success_weight, target.rate, k)
        phases[templates.phase] = PhaseModel(weights, concentration)
    return PolicyModel(outcomes, phases)


def default_policy_model(task: Task, k: int = 10) -> PolicyModel:
    """The policy model that reproduces the paper's dataset composition for ``task``."""
    return policy_model_for(task.outcomes, task.incapability, k)
