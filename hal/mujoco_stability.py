"""Is the emulator's physics still physics? MuJoCo's own signals that it is not.

When MuJoCo meets a NaN, an infinity or a value beyond ``mjMAXVAL`` (1e10) in the
positions, velocities or accelerations, it counts a warning in ``mjData.warning`` and, by
default, **resets the whole simulation to the model's reference pose** (and its time to 0):
a robot pushed with 1e308 N would stand up again at the origin, and a run would carry on as
if nothing happened. Its other warnings say that it dropped constraints or ignored a
control. None of these is a robot's behaviour, so the emulator reports each as a fault
(:attr:`~rbfm_sdk.hal.types.Fault.EMULATOR_UNSTABLE`, with what happened in
:attr:`~rbfm_sdk.hal.types.RobotState.fault_detail`) and halts: it puts back the last state
it had published and stops integrating (time goes on), so what is recorded is the last
physical state plus the fault, never a teleport.

:class:`StabilityWatch` is checked after every batch of physics steps (a control tick in
lockstep, one step in real time): the warning counters are a live view, and a non-finite
state is caught by one sum of the velocities (MuJoCo itself only notices it at the next
step's start): a few µs a tick against ~1.7 ms of physics.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

W = mujoco.mjtWarning
#: the warnings that mean the simulated state is no longer trustworthy, and what each says
WATCHED: dict[int, str] = {
    int(W.mjWARN_BADQACC): "NaN, inf or huge (> 1e10) acceleration",
    int(W.mjWARN_BADQVEL): "NaN, inf or huge (> 1e10) velocity",
    int(W.mjWARN_BADQPOS): "NaN, inf or huge (> 1e10) position",
    int(W.mjWARN_BADCTRL): "NaN, inf or huge control (ignored by MuJoCo)",
    int(W.mjWARN_CONTACTFULL): "contact buffer full (contacts dropped)",
    int(W.mjWARN_CNSTRFULL): "constraint buffer full (constraints dropped)",
}
NON_FINITE = 100  # code: a non-finite velocity that no warning counted yet
NAMES = {int(w): w.name for w in (getattr(W, n) for n in dir(W) if n.startswith("mjWARN_"))}
_log = logging.getLogger("rbfm_sdk.hal.mujoco")


def _log_warning(message: str) -> None:
    _log.warning("MuJoCo: %s", message.strip())


def route_warnings() -> None:
    """Send MuJoCo's warning messages to this module's logger. Without a handler MuJoCo
    prints them and appends them to ``MUJOCO_LOG.TXT`` in the current directory, a file in
    the user's working tree; the warning *counters* that :class:`StabilityWatch` reads are
    kept either way. Idempotent; called when an emulator connects."""
    if mujoco.get_mju_user_warning() is not _log_warning:
        mujoco.set_mju_user_warning(_log_warning)


class StabilityWatch:
    """Latches the first instability of ``data``: :attr:`code` (0: none; ``1 + mjtWarning``
    or :data:`NON_FINITE`), :attr:`info` (the warning's ``lastinfo``: a dof index for the
    BAD* warnings) and :attr:`step` (the physics step count it was seen at)."""

    def __init__(self, data: Any) -> None:
        self._number = data.warning.number  # live views into mjData.warning
        self._lastinfo = data.warning.lastinfo
        self._qvel = data.qvel  # a live view too
        self.code, self.info, self.step = 0, -1, -1

    @property
    def unstable(self) -> bool:
        return self.code != 0

    def check(self, step: int) -> bool:
        """Whether the physics is (now or already) unstable; latches the first cause."""
        if self.code:
            return True
        counts = self._number.tolist()  # ~1 µs; a numpy reduction of 7 ints costs ~3
        for w in WATCHED:
            if counts[w]:
                self.code, self.info, self.step = 1 + w, int(self._lastinfo[w]), step
                return True
        # positions only go non-finite through the velocities (qpos += qvel·dt), so the
        # velocities' sum is the one check (MuJoCo's own comes at the next step's start)
        if not math.isfinite(self._qvel.sum()):
            bad = np.flatnonzero(~np.isfinite(self._qvel))
            self.code, self.info, self.step = NON_FINITE, int(bad[0]) if bad.size else -1, step
            return True
        return False

    def clear(self) -> None:
        """Forget the instability and MuJoCo's counters (after a reset to a chosen pose)."""
        self._number[:] = 0
        self.code, self.info, self.step = 0, -1, -1


def describe(code: float, info: float, step: float, timestep_s: float,
             joint_names: Sequence[str]) -> str:
    """The one-line fault detail of a latched instability (from a state's raw sample)."""
    code, info = int(code), int(info)
    if code == NON_FINITE:
        what = "mujoco: non-finite velocity"
    else:
        w = code - 1
        what = f"MuJoCo {NAMES.get(w, f'warning {w}')}: {WATCHED.get(w, 'unknown warning')}"
    where = ""
    if code == NON_FINITE or code - 1 in (W.mjWARN_BADQACC, W.mjWARN_BADQVEL, W.mjWARN_BADQPOS):
        if 0 <= info < 6:
            where = f" at dof {info} (the pelvis' free joint)"
        elif 6 <= info < 6 + len(joint_names):
            where = f" at dof {info} ({joint_names[info - 6]})"
    return (f"{what}{where} by t = {step * timestep_s:.3f} s: the physics is unstable; the "
            f"emulator halted at its last good state (MuJoCo would have reset the robot to "
            f"its start pose)")
