"""robosuite NutAssemblySquare: the paper's simulated task.

Pick up the square nut by its handle and place it on the square peg with the handle facing left
or right (as seen from the agentview camera). ``TASK`` is what the registry hands out; the
submodules hold the environment (``env``), scripted expert (``expert``), demonstrations
(``demos``), narrator, outcome templates, training presets and pipeline, fidelity measurement,
the simulator as a world model, and the task's commands (``cli``). Only pure-numpy modules are
imported here, so registering the task or reading observation vectors loads no simulator.
"""

from importlib import resources

from ups.tasks.base import IncapabilityTarget, Task
from ups.tasks.instructions import INSTRUCTIONS_FILE, SplitSpec, load_instructions
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT, obs_field, obs_slice, split_obs
from ups.tasks.nut_square.outcomes import MODES, Mode, grasp_phase_done, place_outcome
from ups.tasks.nut_square.phrasing import NutSquarePhrasebook
from ups.tasks.nut_square.simulation import NutSquareSimulation
from ups.tasks.nut_square.templates import NAME, OUTCOMES

TASK = Task(
    name=NAME,
    title="robosuite NutAssemblySquare (simulated)",
    outcomes=OUTCOMES,
    instructions=load_instructions(NAME, resources.files(__name__) / INSTRUCTIONS_FILE),
    # 60 instructions per category: enough for disjoint 40 + 20 splits.
    splits=SplitSpec(n_calibration=40, n_test=20, disjoint=True),
    # The paper's simulation calibration split: 0/40 grasping and 9/40 placing failures. Rates
    # must be positive to be reachable, so "0/40" becomes a small rate (about one in 200).
    incapability={
        "grasp": IncapabilityTarget(rate=0.005, success_weight=0.9),
        "place": IncapabilityTarget(rate=9 / 40, success_weight=0.45),
    },
    simulation=NutSquareSimulation(),
    phrasebook=NutSquarePhrasebook(),
)

__all__ = [
    "MODES",
    "OBS_DIM",
    "OBS_LAYOUT",
    "TASK",
    "Mode",
    "grasp_phase_done",
    "obs_field",
    "obs_slice",
    "place_outcome",
    "split_obs",
]
