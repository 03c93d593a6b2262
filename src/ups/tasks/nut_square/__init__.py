"""robosuite NutAssemblySquare: environment, scripted expert, demonstrations, narrator.

The task of the paper's simulation experiments: pick up the square nut by its handle and place
it on the square peg with the handle facing left or right (as seen from the agentview camera).
Import the submodules directly (``ups.tasks.nut_square.env``, ``.expert``, ``.demos``, ...);
only the pure-numpy ones are imported here, so reading observation vectors does not load MuJoCo.
"""

from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT, obs_field, obs_slice, split_obs
from ups.tasks.nut_square.outcomes import MODES, Mode, grasp_phase_done, place_outcome

__all__ = [
    "MODES",
    "OBS_DIM",
    "OBS_LAYOUT",
    "Mode",
    "grasp_phase_done",
    "obs_field",
    "obs_slice",
    "place_outcome",
    "split_obs",
]
