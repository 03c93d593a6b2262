"""Deployment conditions: where the square nut starts, in the training distribution or outside it.

Why conditions exist: the shipped base policy succeeds about 90% of the time on the initial
states it was trained on, which leaves steering little to fix. Learning from interventions
(a residual policy fitted to the expert's takeovers) is only worth measuring where the base
policy is genuinely incapable often enough to matter, yet the task is still solvable by the
expert that intervenes. A condition names such a deployment regime and says exactly what it
changes, so every command and benchmark can be run under it by name.

How the nut is placed (robosuite 1.5.2, ``NutAssembly._load_model``): a
``SequentialCompositeSampler`` holds one ``UniformRandomSampler`` per nut; the square nut's
(``SquareNutSampler``) draws its centre uniformly from ``x in [-0.115, -0.11]`` and
``y in [0.11, 0.225]`` relative to the table centre (whose xy is the world origin), and its yaw
uniformly over the full turn, all from the environment's seeded generator. The demonstrations
(:mod:`ups.tasks.nut_square.demos`) and every rollout reset through that sampler, so the
policy has seen every yaw but the nut's centre only inside that 0.5 cm x 11.5 cm strip, beside
the robot's start and 34-36 cm short of the square peg (at x = 0.23, y = 0.10).

A condition changes the square nut's sampler ranges and nothing else: the robot's joint noise,
the yaw draw and the order of the generator's draws stay robosuite's, so an initial state is
still a function of its seed alone. ``nominal`` touches nothing at all, so every existing seed
keeps its initial state bit for bit. Shifts are along x: robosuite still places the hidden round
nut (``y in [-0.225, -0.11]``) and keeps the two nuts apart, so a square nut moved towards
``y = 0`` leaves it no valid place (``RandomizationError`` at reset), while an x shift at the
nominal y never comes near it and draws exactly the same random numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

SQUARE_NUT_SAMPLER = "SquareNutSampler"
"""Name of the square nut's placement sampler inside robosuite's composite sampler."""

NOMINAL_NUT_X_RANGE: tuple[float, float] = (-0.115, -0.11)
"""robosuite's own range of the square nut's centre x (world frame, metres)."""
NOMINAL_NUT_Y_RANGE: tuple[float, float] = (0.11, 0.225)
"""robosuite's own range of the square nut's centre y (world frame, metres)."""

_PEG_XY = (0.23, 0.10)
_PEG_CLEARANCE = 0.10
"""A shifted nut must start this far from the square peg's axis: a nut sampled onto or against
the peg would be a different task (and an invalid physical start)."""


@dataclass(frozen=True)
class DeploymentCondition:
    """One deployment regime: where the square nut's centre is drawn from at reset.

    ``None`` keeps robosuite's own range for that coordinate. Ranges are ``(low, high)`` in the
    world frame, metres; the yaw is always robosuite's uniform full turn (the demonstrations
    already cover every yaw, so shifting it would not leave the training distribution).
    """

    name: str
    why: str
    """Why this regime: what it tests and why its ranges are what they are."""
    nut_x_range: tuple[float, float] | None = None
    nut_y_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for label, bounds in (("nut_x_range", self.nut_x_range), ("nut_y_range", self.nut_y_range)):
            if bounds is not None and not bounds[0] <= bounds[1]:
                raise ValueError(f"{self.name}: {label} must be (low, high), got {bounds}")
        if not self.is_nominal:
            # The placement box's nearest point to the peg must keep the clearance.
            dx = _gap(self.x_range, _PEG_XY[0])
            dy = _gap(self.y_range, _PEG_XY[1])
            if (dx * dx + dy * dy) ** 0.5 < _PEG_CLEARANCE:
                raise ValueError(
                    f"{self.name}: nut placements come within {_PEG_CLEARANCE} m of the peg"
                )

    @property
    def is_nominal(self) -> bool:
        return self.nut_x_range is None and self.nut_y_range is None

    @property
    def x_range(self) -> tuple[float, float]:
        """The x range in force (robosuite's own when the condition keeps it)."""
        return self.nut_x_range or NOMINAL_NUT_X_RANGE

    @property
    def y_range(self) -> tuple[float, float]:
        """The y range in force (robosuite's own when the condition keeps it)."""
        return self.nut_y_range or NOMINAL_NUT_Y_RANGE

    def apply(self, robosuite_env: Any) -> None:
        """Set the square nut's sampler ranges of a robosuite ``NutAssemblySquare``.

        Idempotent, and applied before every reset: robosuite rebuilds its samplers when it
        reloads the model (a hard reset), which would silently bring the nominal ranges back.
        The nominal condition leaves the sampler untouched (not even re-assigned), which is what
        keeps existing seeds' initial states identical.
        """
        if self.is_nominal:
            return
        samplers = getattr(robosuite_env.placement_initializer, "samplers", {})
        sampler = samplers.get(SQUARE_NUT_SAMPLER)
        if sampler is None or not hasattr(sampler, "x_range"):
            raise RuntimeError(
                f"robosuite's placement initializer has no uniform '{SQUARE_NUT_SAMPLER}' "
                f"(samplers: {sorted(samplers)}); this robosuite version places nuts differently"
            )
        # robosuite stores its ranges as lists; keep the same types so its code paths match.
        sampler.x_range = list(self.x_range)
        sampler.y_range = list(self.y_range)


def _gap(bounds: tuple[float, float], value: float) -> float:
    """Distance from ``value`` to the interval ``bounds`` (0 inside it)."""
    return max(bounds[0] - value, 0.0, value - bounds[1])


NOMINAL = DeploymentCondition(
    name="nominal",
    why="The training distribution: robosuite's own placement, as in every demo and rollout.",
)

SHIFTED = DeploymentCondition(
    name="shifted",
    why=(
        "The nut starts 5-11.5 cm further from the robot, towards the pegs, than in any "
        "demonstration (centre x in [-0.06, 0.0] instead of [-0.115, -0.11]; y and yaw as in "
        "training). The policy reads absolute positions, so its reach, grasp and carry are off "
        "its training distribution from the first step; the range straddles where that breaks "
        "it (a pilot on other seeds: about 90% success 5-7 cm out, none beyond 11 cm), so it "
        "fails on some initial states for every sample and only sometimes on others. The nut "
        "stays well within the arm's reach and 23 cm or more from the square peg, and the "
        "scripted expert places it there in either mode."
    ),
    nut_x_range=(-0.06, 0.0),
)

CONDITIONS: dict[str, DeploymentCondition] = {c.name: c for c in (NOMINAL, SHIFTED)}


def get_condition(condition: str | DeploymentCondition) -> DeploymentCondition:
    """The condition of a name (or the condition itself); a ValueError names the known ones."""
    if isinstance(condition, DeploymentCondition):
        return condition
    try:
        return CONDITIONS[condition]
    except KeyError:
        raise ValueError(
            f"unknown deployment condition {condition!r} (known: {', '.join(CONDITIONS)})"
        ) from None
