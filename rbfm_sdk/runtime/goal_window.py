"""The tracker's goal window: the reference frames ``tracker.goal_offsets`` ticks ahead
that each tick's ``act`` gets.

While the loop tracks the plan the window is read from the chunk buffer (refined by the
reach refiner where there is one); while the tracker balances a ramp (HOLD, STOPPING) it
is a stand-in-place reference (:meth:`GoalWindow.ramp_goals`). After a tick's write the
next tick's window is read ahead (:meth:`GoalWindow.prepare_next`) and handed to a
tracker that declares :class:`~rbfm_sdk.interfaces.GoalPreparing`; the next tick uses it
if nothing changed in between (the buffer's revision, the ramp's serial).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rbfm_sdk.hal.types import RootPose
from rbfm_sdk.interfaces import GoalPreparing, Tracker
from rbfm_sdk.math3d import from_yaw, yaw
from rbfm_sdk.motion import FRAME_DIM, JOINTS, ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.chunks import ChunkBuffer
from rbfm_sdk.runtime.reach_refine import ReachRefiner
from rbfm_sdk.runtime.safety import Supervisor


class GoalWindow:
    """This tick's goals (:attr:`goals`, ``(len(offsets), 36)`` world frame) and the next
    tick's (:attr:`next_goals`), for ``tracker`` over ``buffer``."""

    def __init__(self, tracker: Tracker, supervisor: Supervisor, buffer: ChunkBuffer,
                 refiner: ReachRefiner | None = None) -> None:
        self.sup, self.buffer, self.refiner = supervisor, buffer, refiner
        self.offsets = tuple(int(o) for o in tracker.goal_offsets)
        self.goals = np.zeros((len(self.offsets), FRAME_DIM))
        # the next tick's window, read after this tick's write, and the buffer revision and
        # tick it was read at; the tracker's prepare() works on it
        self.next_goals = np.zeros_like(self.goals)
        self._next_key: tuple[int, str, int] = (-1, "", -1)  # (tick, "plan" | "ramp", rev.)
        self._prepare: Callable[[np.ndarray], None] | None = (
            tracker.prepare if isinstance(tracker, GoalPreparing) else None)
        self._ramp_start: tuple[int, np.ndarray, float] | None = None  # serial, q0, z0

    def this_tick(self, tick: int, root: RootPose, ramp: bool) -> np.ndarray:
        """Tick ``tick``'s goals into :attr:`goals`: the planned reference (the window
        prepared after the last write where it still holds), or with ``ramp`` the
        stand-in-place reference at ``root``."""
        if ramp:
            if self._next_key == (tick, "ramp", self.sup.ramp_serial):
                np.copyto(self.goals, self.next_goals)  # prepared after the last write
            else:
                self.ramp_goals(root, self.goals)
        elif self._next_key == (tick, "plan", self.buffer.revision):
            np.copyto(self.goals, self.next_goals)  # read after the last tick's write
        elif self.buffer.window(tick, self.offsets, self.goals) and self.refiner is not None:
            self.refiner.apply(self.goals)
        return self.goals

    def prepare_next(self, k: int, active: bool, root: RootPose | None) -> None:
        """After tick ``k``'s write: the window of tick ``k + 1`` (``active``: the plan's,
        refined; else, while the tracker balances the ramp that ran this tick, the ramp's
        goals at this tick's ``root``) and the tracker's ``prepare`` on it."""
        sup = self.sup
        if active and self.buffer.window(k + 1, self.offsets, self.next_goals):
            self._next_key = (k + 1, "plan", self.buffer.revision)
            if self.refiner is not None:
                self.refiner.apply(self.next_goals)
        elif (sup.tracks_ramp and root is not None
              and self._ramp_start is not None and self._ramp_start[0] == sup.ramp_serial):
            self.ramp_goals(root, self.next_goals)  # this tick's root
            self._next_key = (k + 1, "ramp", sup.ramp_serial)
        else:
            return
        if self._prepare is not None:
            self._prepare(self.next_goals)

    def ramp_goals(self, root: RootPose, out: np.ndarray) -> None:
        """Goals while the tracker balances HOLD / STOPPING, into ``out``: stand where you
        are (at ``root``: this tick's, or the last tick's where they were prepared after its
        write), heading kept, upright, holding the pose and pelvis height the ramp began
        from (the last command). Feeding it the ramp's joints instead tipped the demo robot
        over during STOPPING in 4 of 4 runs (the stand-in-place ramp is far from what it was
        trained on); holding the pose kept all 4 upright until the ramp's duration ended in
        damping."""
        if self._ramp_start is None or self._ramp_start[0] != self.sup.ramp_serial:
            self._ramp_start = (self.sup.ramp_serial, self.sup.ramp_q.copy(),
                                float(root.pos_m[2]))
        _, q0, z0 = self._ramp_start
        out[:, ROOT_POS] = root.pos_m
        out[:, 2] = z0
        out[:, ROOT_QUAT] = from_yaw(float(yaw(root.quat_wxyz)))
        out[:, JOINTS] = q0
