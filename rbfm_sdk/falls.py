"""The one fall rule, shared by the safety supervisor, the expert corpus recorder, the tracker
evaluation and DAgger (the runtime and the training code both import it; it imports
nothing of either).

A humanoid has fallen when its pelvis is at or below a height, or, where its orientation
is known, when the pelvis tilts more than a bound from upright. The paper's failure
definition (appendix, "Metrics": "the torso or pelvis height dropping to ≤ 30cm") is the
firmware config's ``safety.fall_height_m`` (0.3 m), which the supervisor (with
``safety.tilt_max_rad``) and the tracker evaluation use. Data generation stops earlier,
at :data:`FALLING_HEIGHT_M`: the G1's pelvis stands at 0.78 m and the deepest squat
of the training corpora lowers it by 0.2 m, so a pelvis at 0.5 m is already falling; a
clip or rollout is ended there rather than recorded on to the floor.
"""

from __future__ import annotations

import math

FALLING_HEIGHT_M = 0.5  # data generation: the pelvis this low only when falling


def is_fallen(pelvis_z_m: float, height_m: float, *, tilt_rad: float = 0.0,
              tilt_max_rad: float = math.inf) -> bool:
    """Fallen: the pelvis height ``pelvis_z_m`` at or below ``height_m`` (world z, m), or
    the pelvis tilt ``tilt_rad`` (the angle between its z axis and world z) above
    ``tilt_max_rad``. Without a tilt bound the height alone decides."""
    return bool(pelvis_z_m <= height_m or tilt_rad > tilt_max_rad)
