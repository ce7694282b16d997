"""Inverse dynamics of reference motion on the SDK's G1 model (:mod:`rbfm_sdk.g1_model`).

Two users: motion curation (is a motion physically feasible: ZMP, friction, torques) and the
tracker's **feed-forward**: the joint torques the reference needs, sent as a joint-target
offset ``tau / kp`` so that the stiff PD holds the reference instead of sagging under gravity
and lagging the motion (:class:`rbfm_sdk.models.observation.ObsSpec` ``feedforward``).

:meth:`ReferenceDynamics.frame` works on three consecutive 50 fps frames:

* the **stance feet** are those whose soles are within ``contact_height_m`` of the lowest
  sole (a reference that floats or sinks a little still stands on the floor);
* joint velocities and accelerations are central differences of the frames; the **root's**
  velocity and acceleration are the ones that keep the stance feet still (``J_c q̇ = 0``,
  ``J_c q̈ + J̇_c q̇ = 0``), not differences of the reference's root trajectory: a planner's
  root jitters frame to frame (the demo planner's chunks from a corpus walk prefix: forward
  root acceleration RMS 2.7–4.0 m/s² over three seeds, against 0.45 m/s² on that corpus walk)
  and, in closed loop, its differences made the ankle feed-forward swing by ±40 N·m per tick;
* the ground reaction is spread over the feet as least-norm wrenches in which a foot
  moment costs as much as a force on a ``MOMENT_ARM_M`` lever: the body's weight moves by
  transferring force between the feet, not by ankle moments. Between ``contact_height_m``
  and ``SUPPORT_FADE_M`` above the lower sole the torques blend linearly from double to
  single support on the lower foot, so a planner's feet that float a few millimetres apart do
  not switch the reaction between the two at once: with a hard 5 mm cut, a closed-loop
  "reach the target" chunk whose right sole hovered 6–8 mm above the left put the whole
  weight on the left leg (37 N·m of hip and ankle roll feed-forward) while the robot stood on
  both feet, and pushed it over sideways.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.motion import FPS

MOMENT_ARM_M = 0.05
CONTACT_HEIGHT_M = 0.005
SUPPORT_FADE_M = 0.015  # a foot this far above the lowest sole carries no reaction
# (25 mm cost the teacher 2 of the 10 test-split corpus walks: a lifting foot kept weight)
FEET = ("left_ankle_roll_link", "right_ankle_roll_link")


@dataclass(frozen=True)
class FrameDynamics:
    tau_nm: np.ndarray  # (n,) joint torques, SDK order
    stance: np.ndarray  # (2,) bool: left, right foot on the floor
    com_m: np.ndarray  # (3,) whole-body centre of mass, world
    com_vel_m_s: np.ndarray  # (3,)
    feet_m: np.ndarray  # (2, 3) ankle-roll link origins, world


@dataclass(frozen=True)
class Reaction:
    """Ground reaction wrenches ``(k, 6)`` (force, moment; world, about ``points_m``) of the
    feet asked for, and the joint torques ``(n,)`` that go with them."""

    wrenches: np.ndarray
    points_m: np.ndarray  # (k, 3): each foot's ankle origin projected on the floor
    tau_nm: np.ndarray


class ReferenceDynamics:
    """One MjModel/MjData for inverse dynamics of reference frames (not thread-safe)."""

    def __init__(self, robot: RobotConfig, contact_height_m: float = CONTACT_HEIGHT_M) -> None:
        import mujoco

        from rbfm_sdk.g1_model import build_model

        self._mj = mujoco
        self.model = build_model(robot)
        self.data = mujoco.MjData(self.model)
        self.contact_height_m = contact_height_m
        m = self.model
        self.feet = np.array([m.body(f).id for f in FEET])
        self.soles = np.array([[m.geom(f"{s}_sole_{k}").id for k in range(4)]
                               for s in ("left", "right")])
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._jac_com = np.zeros((3, m.nv))
        self._v01, self._v12 = np.zeros(m.nv), np.zeros(m.nv)  # per-call buffers (50 Hz)
        self._wrench_scale = np.tile([1.0, 1.0, 1.0, MOMENT_ARM_M, MOMENT_ARM_M, MOMENT_ARM_M], 2)
        self._chol = np.zeros((6, 6))  # _spd_solve's factor (6×6 normal equations)...
        self._sol = np.zeros(6)  # ...and its solution (copied out by every caller)

    def sole_lift_m(self, frame: np.ndarray) -> float:
        """How far the higher foot's lowest sole point is above the other's in ``frame``
        ``(36,)`` (m): a stepping reference lifts a foot, a standing one keeps both down."""
        d = self.data
        d.qpos[:] = frame
        self._mj.mj_kinematics(self.model, d)
        z = d.geom_xpos[self.soles, 2].min(axis=-1)
        return float(abs(z[0] - z[1]))

    def frame(self, frames: np.ndarray) -> FrameDynamics:
        """Inverse dynamics at the middle of three consecutive 50 fps frames ``(3, 36)``."""
        stance, height, qvel = self._inverse_dynamics(frames)
        mj, m, d = self._mj, self.model, self.data
        mj.mj_jacSubtreeCom(m, d, self._jac_com, 1)
        return FrameDynamics(tau_nm=self._support_torques(height), stance=stance,
                             com_m=d.subtree_com[1].copy(), com_vel_m_s=self._jac_com @ qvel,
                             feet_m=d.xpos[self.feet].copy())

    def torques(self, frames: np.ndarray) -> np.ndarray:
        """:meth:`frame`'s ``tau_nm`` alone (the tracker's feed-forward, every tick)."""
        _, height, _ = self._inverse_dynamics(frames)
        return self._support_torques(height)

    def _spd_solve(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``a⁻¹ b`` for a symmetric positive definite 6×6 ``a`` (MuJoCo's Cholesky: 5 µs
        here, against 21 µs for ``np.linalg.solve``). The result is a buffer the next call
        overwrites: use it before calling again."""
        mj, chol, out = self._mj, self._chol, self._sol
        chol[:] = a
        mj.mju_cholFactor(chol, 0.0)
        mj.mju_cholSolve(out, chol, b)
        return out

    def _inverse_dynamics(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
        """``mj_inverse`` at the middle frame (see the module doc): ``(stance, sole height
        above the lower sole (2,), qvel)``; ``data`` holds its state."""
        mj, m, d = self._mj, self.model, self.data
        dt = 1.0 / FPS
        v01, v12 = self._v01, self._v12
        mj.mj_differentiatePos(m, v01, dt, frames[0], frames[1])
        mj.mj_differentiatePos(m, v12, dt, frames[1], frames[2])
        qvel, qacc = 0.5 * (v01 + v12), (v12 - v01) / dt
        d.qpos[:] = frames[1]
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        sole_z = d.geom_xpos[self.soles, 2].min(axis=-1)
        height = sole_z - sole_z.min()
        stance = height < self.contact_height_m
        feet = tuple(int(s) for s in np.flatnonzero(stance))
        jac_c = np.concatenate([self._body_jac(s) for s in feet])
        base, rest = jac_c[:, :6], jac_c[:, 6:]
        normal = base.T @ base  # least squares by the normal equations (6×6, full rank)
        qvel[:6] = self._spd_solve(normal, base.T @ (-rest @ qvel[6:]))
        d.qvel[:] = qvel
        mj.mj_comVel(m, d)
        jdot_v = np.concatenate([self._body_jac_dot(s) for s in feet]) @ qvel
        qacc[:6] = self._spd_solve(normal, base.T @ (-rest @ qacc[6:] - jdot_v))
        self.inverse(qvel, qacc)
        return stance, height, qvel

    def inverse(self, qvel: np.ndarray, qacc: np.ndarray) -> None:
        """``mj_inverse`` at ``data.qpos`` without contacts: ``data.qfrc_inverse`` is the
        generalised force the motion needs (the root's 6 rows from the ground)."""
        mj, m, d = self._mj, self.model, self.data
        saved = m.opt.disableflags
        m.opt.disableflags = saved | int(mj.mjtDisableBit.mjDSBL_CONSTRAINT)
        try:
            d.qvel[:], d.qacc[:] = qvel, qacc
            mj.mj_inverse(m, d)
        finally:
            m.opt.disableflags = saved

    def _support_torques(self, height: np.ndarray) -> np.ndarray:
        """Joint torques with the reaction on the feet by their sole ``height`` (2,) above
        the lower one: double support, single, or the blend between (module doc)."""
        lower = int(np.argmin(height))
        w = min(max(float(SUPPORT_FADE_M - height[1 - lower])
                    / (SUPPORT_FADE_M - self.contact_height_m), 0.0), 1.0)
        if w == 1.0:
            return self.reaction((0, 1)).tau_nm
        single = self.reaction((lower,)).tau_nm
        return single if w == 0.0 else w * self.reaction((0, 1)).tau_nm + (1.0 - w) * single

    def reaction(self, feet: tuple[int, ...]) -> Reaction:
        """Spread the root rows of ``data.qfrc_inverse`` over ``feet`` (see module doc)."""
        mj, m, d = self._mj, self.model, self.data
        qfrc = d.qfrc_inverse
        if not feet:
            return Reaction(np.zeros((0, 6)), np.zeros((0, 3)), qfrc[6:].copy())
        blocks, points = [], []
        for s in feet:
            c = d.xpos[self.feet[s]].copy()
            c[2] = 0.0
            mj.mj_jac(m, d, self._jacp, self._jacr, c, self.feet[s])
            blocks.append(np.concatenate([self._jacp, self._jacr]))
            points.append(c)
        jac = np.concatenate(blocks)  # (6k, nv)
        scale = self._wrench_scale[:6 * len(feet)]
        a = jac[:, :6].T * scale  # (6, 6k): least-norm solution of a·x = qfrc[:6]
        lam = scale * (a.T @ self._spd_solve(a @ a.T, qfrc[:6]))
        return Reaction(lam.reshape(-1, 6), np.array(points),
                        qfrc[6:] - jac[:, 6:].T @ lam)

    def _body_jac(self, s: int) -> np.ndarray:
        self._mj.mj_jacBody(self.model, self.data, self._jacp, self._jacr, self.feet[s])
        return np.concatenate([self._jacp, self._jacr])

    def _body_jac_dot(self, s: int) -> np.ndarray:
        d = self.data
        self._mj.mj_jacDot(self.model, d, self._jacp, self._jacr, d.xpos[self.feet[s]],
                           self.feet[s])
        return np.concatenate([self._jacp, self._jacr])
