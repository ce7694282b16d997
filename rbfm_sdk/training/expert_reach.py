"""The reaching arm of the expert corpus's reach clips: while the RL expert keeps the legs and
the balance, one arm (shoulder and elbow) is taken over and its targets come from hand IK on
the measured frame (:class:`~rbfm_sdk.training.ik.G1Kinematics`), corrected tick by tick so
that the palm ends on the target whatever the arm's PD sags; the expert goes on seeing the
arm where its own targets would have put it."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig

ARM_ONLY = {0: np.array([15, 16, 17, 18]), 1: np.array([22, 23, 24, 25])}  # shoulder, elbow
ARM_GAIN = 0.05  # per tick: the share of the measured palm error's IK step integrated
ARM_BIAS_MAX_RAD = 0.4

Arm = tuple[np.ndarray, np.ndarray]  # (joint indices, their targets (rad))


@dataclass(frozen=True, kw_only=True)
class ReachPlan:
    """After the pursuit stops: settle, move the palm to the target along a quintic over
    ``reach`` ticks, hold it there for ``hold`` ticks; the clip then ends."""

    side: int  # 0 left, 1 right
    settle: int
    reach: int
    hold: int

    @property
    def ticks(self) -> int:
        return self.settle + self.reach + self.hold

    def weight(self, j: int) -> float:
        """How far along to the target ``j`` ticks after the stop (0..1)."""
        u = min(1.0, max(0.0, (j - self.settle) / self.reach))
        return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)


class ReachingArm:
    """A reach's state: the arm as the expert observes it (its own targets), the kinematic
    IK path, and the integrated correction of the measured palm error. One per recorder,
    carried from reach to reach (each reach sets it up again: :meth:`begin`, and
    :meth:`step` at the end of the settle)."""

    def __init__(self, robot: RobotConfig) -> None:
        self.robot = robot
        self.seen = np.zeros(0)
        self._kin_q = np.zeros(0)
        self._bias = np.zeros(0)
        self._kin: Any = None

    def kinematics(self) -> Any:
        """The hand IK (:class:`~rbfm_sdk.training.ik.G1Kinematics`), built on first use."""
        if self._kin is None:
            from rbfm_sdk.training.ik import G1Kinematics

            self._kin = G1Kinematics(self.robot)
        return self._kin

    def observed(self, state: Any, cols: np.ndarray) -> Any:
        """``state`` as the expert sees it: its arm ``cols`` at its own last targets, still."""
        q_obs, dq_obs = state.q_rad.copy(), state.dq_rad_s.copy()
        q_obs[cols], dq_obs[cols] = self.seen, 0.0
        return replace(state, q_rad=q_obs, dq_rad_s=dq_obs)

    def begin(self, frame: np.ndarray, side: int, q_expert: np.ndarray
              ) -> tuple[Arm, np.ndarray]:
        """A reach takes the arm over from the expert's own last targets: ``(arm, the palm's
        start)``; the expert goes on seeing its arm where it left it."""
        cols = ARM_ONLY[side]
        self.seen = frame[7:][cols]
        return (cols, q_expert[cols].copy()), self.palm(frame, side)

    def palm(self, frame: np.ndarray, side: int) -> np.ndarray:
        """The palm of hand ``side`` (0 left, 1 right) in the world, at the 36-dim ``frame``."""
        kin = self.kinematics()
        kin.set_frame(frame)
        return kin.hand_pos(side).copy()

    def step(self, frame: np.ndarray, reach: ReachPlan, j: int, target_w: np.ndarray,
             arm: Arm, palm0: np.ndarray) -> Arm:
        """The reaching arm's next targets: a kinematic hand-IK path (solved from the last
        kinematic arm, not the measured one: smooth, no feedback through the arm's slow PD)
        toward the palm's point on its way to the target, plus a slowly integrated
        correction from the *measured* palm error (the PD sags under gravity). Integrating
        the measured error alone at 0.3 per tick oscillated the arm by up to 1.4 rad."""
        cols = arm[0]
        kin = self.kinematics()
        if j == reach.settle:
            self._kin_q = frame[7:][cols].copy()
            self._bias = arm[1] - self._kin_q  # continuous with the expert's targets
        w = reach.weight(j)
        goal = (1.0 - w) * palm0 + w * target_w
        f_kin = frame.copy()
        f_kin[7:][cols] = self._kin_q
        self._kin_q = kin.solve_hand(f_kin, reach.side, goal, f_kin[7:], joints=cols).q[cols]
        measured = kin.solve_hand(frame, reach.side, goal, frame[7:], joints=cols).q[cols]
        self._bias = np.clip(self._bias + ARM_GAIN * (measured - frame[7:][cols]),
                             -ARM_BIAS_MAX_RAD, ARM_BIAS_MAX_RAD)
        r = self.robot
        return cols, np.clip(self._kin_q + self._bias, np.asarray(r.q_min)[cols],
                             np.asarray(r.q_max)[cols])
