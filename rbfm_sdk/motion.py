"""The compact 36-dim motion frame and the planning constants of the paper.

Frame layout (paper §3.1 "Auto-Regressive Formulation and Compact Representation")::

    x = [root_pos_w (3), root_quat_w wxyz (4), q (29, Unitree SDK order)]   # (36,)

World frame: z up, origin at the robot's initial footprint, x along its initial heading.
"""

from __future__ import annotations

FRAME_DIM = 36
ROOT_POS = slice(0, 3)
ROOT_QUAT = slice(3, 7)
JOINTS = slice(7, 36)

FPS = 50  # control and reference rate, Hz (appendix "Additional Details": 50 Hz controller)
PREFIX_LEN = 20  # measured frames the planner conditions on (appendix "Additional Details")
CHUNK_LEN = 40  # frames per planned chunk (appendix "Additional Details")
N_BUF = 10  # replan when fewer unexecuted frames remain (§3.2 "Asynchronous Replanning")
