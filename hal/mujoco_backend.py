"""The ``mujoco`` backend: the G1 emulator (the SDK's default backend).

This module is the backend (lifecycle, time, commands, reads, resets); its other rooms are the
physics (the driver's law, the rate: :mod:`~rbfm_sdk.hal.mujoco_physics`), sensors and thermal
model (:mod:`.mujoco_sensors`), frames and viewer (:mod:`.mujoco_render`), options
(:mod:`.mujoco_options`).

Modes: **lockstep** (default; ``advance(dt_s)`` moves simulated time, deterministic for a given
seed, ``clock_s()`` is simulated time) or **real time** (``lockstep=False``: a thread paces
physics to ``time.monotonic()``; :meth:`MujocoBackend.realtime_stats` reports the real-time
factor and step lateness). Before the first command the motors are in damping mode.

The emulator does not lie: a physics instability (MuJoCo's warnings, a non-finite state,
MuJoCo's own reset to the start pose) is flagged :attr:`Fault.EMULATOR_UNSTABLE` in every
state from then on, named in :attr:`RobotState.fault_detail`, and the physics halts at its
last good state (:mod:`~rbfm_sdk.hal.mujoco_stability`). The motor thermal model heats with
the driver's clamped torque, so it saturates at ambient + 60 °C (95 °C by default) however
hard the robot is pushed.

Where real-time physics runs (``MujocoOptions.process``): ``create_backend("mujoco",
lockstep=False)`` gives :class:`~rbfm_sdk.hal.mujoco_process.MujocoProcessBackend`, this
emulator in its own process behind shared memory, as a real robot is outside the loop's process;
``process=False`` keeps it a thread of the caller's (sharing its GIL: 14 deadline misses in 10 s
on issue 14's 2-core machine). ``MujocoBackend`` itself, and so lockstep, is always in-process.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import HalError
from rbfm_sdk.g1_model import ROOT_BODY, build_model, load_body_table
from rbfm_sdk.hal.base import BackendOptions, RobotBackend
from rbfm_sdk.hal.mujoco_options import ElasticBand, MujocoOptions, checked_push
from rbfm_sdk.hal.mujoco_physics import (
    Push,
    band_force,
    body_id,
    checked_q,
    checked_root,
    feet_on_floor_z,
)
from rbfm_sdk.hal.mujoco_realtime import RealtimePacer, RealtimeStats
from rbfm_sdk.hal.mujoco_render import (
    MARKER_RGBA,
    MARKER_SIZE,
    SKY_RGBA,
    PassiveViewer,
    VideoCamera,
)
from rbfm_sdk.hal.mujoco_sensors import RAW_HEAD, StateDelay, ThermalModel, build_state
from rbfm_sdk.hal.mujoco_stability import StabilityWatch, describe, route_warnings
from rbfm_sdk.hal.types import JointCommand, RobotState

__all__ = ["MARKER_RGBA", "MARKER_SIZE", "RAW_HEAD", "SKY_RGBA", "ElasticBand",  # re-exports
           "MujocoBackend", "MujocoOptions", "build_state", "checked_push"]


class MujocoBackend(RobotBackend):
    """The emulator. ``model``/``data`` are public for inspection (lock them in real time)."""

    name = "mujoco"
    Options = MujocoOptions
    options: MujocoOptions

    @classmethod
    def for_options(cls, options: BackendOptions) -> type[RobotBackend]:
        """Real time with ``process=True`` (the default) runs in the emulator process."""
        assert isinstance(options, MujocoOptions)
        if options.lockstep or not options.process:
            return cls
        from rbfm_sdk.hal.mujoco_process import MujocoProcessBackend

        return MujocoProcessBackend

    def __init__(self, robot: RobotConfig, options: MujocoOptions | None = None) -> None:
        super().__init__(robot, options)
        self.lockstep = self.options.lockstep
        self.commands_sent = 0  # commands that reached the emulated motors
        self.last_command: JointCommand | None = None
        self.model: Any = None
        self.data: Any = None
        self.lock = threading.RLock()
        self._q0 = self._initial_q()
        self._steps = 0
        self._pushes: list[Push] = []
        self._pending: collections.deque[tuple[int, JointCommand]] = collections.deque()
        self._dirty = True
        self._pacer: RealtimePacer | None = None
        self._viewer: PassiveViewer | None = None
        self._video: VideoCamera | None = None

    # ------------------------------------------------------------------ lifecycle hooks

    def emulator(self) -> MujocoBackend:
        return self

    def _connect(self) -> None:
        route_warnings()  # MuJoCo's messages to logging, not MUJOCO_LOG.TXT in the cwd
        o = self.options
        self.model = build_model(self.robot, load_body_table(o.body_table), timestep_s=o.timestep_s)
        self.data = mujoco.MjData(self.model)
        self._rng = np.random.default_rng(o.seed)
        self._thermal = ThermalModel(o.ambient_temp_c, self.robot.n_joints)
        self._lat_cmd = int(round(o.command_latency_s / o.timestep_s))
        self._lat_state = int(round(o.state_latency_s / o.timestep_s))
        self._history = StateDelay(self._lat_state)
        self._band = o.elastic_band
        self._band_body = self._body_id(o.elastic_band.body) if o.elastic_band else -1
        self._passive_damping = self.robot.array("damping_nm_s_per_rad")
        self._kd = np.zeros(self.robot.n_joints)
        # _clamp runs before every physics step: views into the model / data and a scratch
        # row made once (each attribute read of an MjModel / MjData array makes a new view)
        self._joint_qvel = self.data.qvel[6:]
        self._force_lo = self.model.actuator_forcerange[:, 0]
        self._force_hi = self.model.actuator_forcerange[:, 1]
        self._tau_max = self.robot.tau_max
        self._kdv = np.zeros(self.robot.n_joints)
        self._pelvis = self._body_id(ROOT_BODY)
        self._sole_geoms = np.array([i for i in range(self.model.ngeom)
                                     if "_sole_" in (self.model.geom(i).name or "")])
        self._watch = StabilityWatch(self.data)
        self._good = np.zeros(self.model.nq + self.model.nv)  # the state before a batch
        self.reset(self._q0, o.initial_root_pos_m, o.initial_root_quat_wxyz)
        self._apply(JointCommand.damping(self.robot, self._q0))
        if o.viewer:
            self._viewer = PassiveViewer(self.model, self.data)
        if not o.lockstep:
            self._pacer = RealtimePacer(self._realtime_step, o.timestep_s)
            self._pacer.start()

    def _close(self, was_connected: bool) -> None:
        if self.data is not None and was_connected:
            with self.lock:  # the last thing the motors get is damping
                self._pending.clear()
                self._apply(JointCommand.damping(self.robot, self.data.qpos[7:].copy()))
        if self._pacer is not None:
            self._pacer.stop()
        for res in (self._viewer, self._video):
            if res is not None:
                res.close()
        self._viewer = self._video = None

    # ------------------------------------------------------------------ time

    def clock_s(self) -> float:
        if not self.lockstep:
            return time.monotonic()
        return self._steps * self.options.timestep_s

    def advance(self, dt_s: float) -> None:
        """Step physics by ``dt_s`` (a whole number of ``timestep_s``); lockstep only."""
        self._require_connected("advance")
        if not self.lockstep:
            raise HalError("mujoco: advance() is for lockstep mode; in real-time mode "
                           "(lockstep=False) the physics thread moves time")
        n = int(round(dt_s / self.options.timestep_s))
        if n < 0 or abs(n * self.options.timestep_s - dt_s) > 1e-9:
            raise HalError(f"mujoco: advance({dt_s}) is not a whole number of "
                           f"timestep_s = {self.options.timestep_s}")
        with self.lock:
            self._run_steps(n)
        self._sync_viewer()

    def _run_steps(self, n: int) -> None:
        m, d = self.model, self.data
        if self._watch.unstable:  # halted (see mujoco_stability): time goes on, physics not
            self._steps += n
            return
        nq, good = m.nq, self._good
        good[:nq], good[nq:] = d.qpos, d.qvel
        for _ in range(n):
            if self._pushes or self._pending or self._band_body >= 0:
                self._due_events()
            self._clamp()
            mujoco.mj_step(m, d)
            self._steps += 1
            if self._lat_state > 0:
                self._history.record(self._steps, self._raw())
        if self._pending:
            self._due_events()
        if self._watch.check(self._steps):
            self._halt()
            return
        self._heat(n * self.options.timestep_s)
        self._dirty = True

    def _halt(self) -> None:
        """Put back the state from before the batch that went unstable (MuJoCo may have
        reset it to the model's reference pose meanwhile) and stop the physics there."""
        nq, d = self.model.nq, self.data
        d.qpos[:], d.qvel[:] = self._good[:nq], self._good[nq:]
        d.xfrc_applied[:] = 0.0  # (the sensors' mj_forward never resets: only mj_step)
        self._pushes.clear()
        self._history.clear()  # a delayed read must not show the teleport either
        self._dirty = True

    def _clamp(self) -> None:
        """Shift the actuator force range by the implicit damping torque ``kd·dq`` so that the
        total driver torque ``actuator − kd·dq`` stays within ``±tau_max`` (see g1_model)."""
        kdv = np.multiply(self._kd, self._joint_qvel, out=self._kdv)
        np.subtract(kdv, self._tau_max, out=self._force_lo)
        np.add(kdv, self._tau_max, out=self._force_hi)

    def _due_events(self) -> None:
        while self._pending and self._pending[0][0] <= self._steps:
            self._apply(self._pending.popleft()[1])
        xfrc = self.data.xfrc_applied
        xfrc[:] = 0.0
        self._pushes = [p for p in self._pushes if p.end_step > self._steps]
        for p in self._pushes:
            xfrc[p.body_id, :3] += p.force_n
        if self._band_body >= 0:
            xfrc[self._band_body, :3] += band_force(self.model, self.data, self._band,
                                                     self._band_body)

    def _heat(self, dt_s: float) -> None:
        if not self.options.thermal_model:
            return
        # the motor's torque: the actuator's part and the implicit kd·dq part (g1_model),
        # which the driver clamps to ±tau_max, so the model saturates at ambient + rise
        tau = self.data.actuator_force - self._kd * self._joint_qvel
        self._thermal.heat(tau, self._tau_max, dt_s)

    # ------------------------------------------------------------------ commands

    def _write_command(self, command: JointCommand) -> None:
        self._check_thread()
        with self.lock:
            if self._lat_cmd > 0:
                self._pending.append((self._steps + self._lat_cmd, command))
            else:
                self._apply(command)

    def _apply(self, command: JointCommand) -> None:
        kp = np.asarray(command.kp_nm_per_rad)
        kd = np.asarray(command.kd_nm_s_per_rad)
        self.model.actuator_biasprm[:, 1] = -kp
        self.model.dof_damping[6:] = self._passive_damping + kd  # the -kd·dq part, implicit
        self._kd = kd.copy()
        self.data.ctrl[:] = kp * command.q_rad + kd * command.dq_rad_s + command.tau_ff_nm
        self.last_command = command
        self.commands_sent += 1
        self._dirty = True

    def push(self, body_name: str, force_n: Sequence[float], duration_s: float) -> None:
        """Apply ``force_n`` (3,) N, world frame, at ``body_name``'s centre of mass for
        ``duration_s`` from now (e.g. 100 N for 0.1 s on ``torso_link``)."""
        self._require_connected("push")
        force = checked_push(force_n, duration_s)
        steps = max(1, int(round(duration_s / self.options.timestep_s)))
        with self.lock:
            self._pushes.append(Push(self._body_id(body_name), force, self._steps + steps))

    def set_elastic_band(self, band: ElasticBand | None) -> None:
        """Hang the robot on ``band`` from now on, or release it (``None``)."""
        self._require_connected("set_elastic_band")
        with self.lock:
            self._band = band
            self._band_body = self._body_id(band.body) if band is not None else -1
            if band is None:
                self.data.xfrc_applied[:] = 0.0
                self._due_events()

    # ------------------------------------------------------------------ state

    def _read_state(self) -> RobotState:
        self._check_thread()
        return self._state(self.sample())

    def sample(self) -> np.ndarray:
        """The raw sample a read sees now (state latency applied): ``[step, instability
        code, info, step, qpos, qvel, sensordata, kd]`` (:data:`RAW_HEAD` leading words) as
        one new float64 array; :func:`build_state` makes it a :class:`RobotState`. The
        emulator process publishes one after every physics step."""
        with self.lock:
            if self._lat_state > 0 and self._history:
                return self._history.read(self._steps)
            return self._raw()

    @property
    def instability(self) -> str | None:
        w = getattr(self, "_watch", None)  # made by connect()
        if w is None or not w.unstable:
            return None
        return describe(w.code, w.info, w.step, self.options.timestep_s, self.robot.joint_names)

    @property
    def motor_temp_c(self) -> np.ndarray:
        """The thermal model's motor temperatures (a live array: copy it to keep it)."""
        return self._thermal.temp_c

    def _raw(self) -> np.ndarray:
        """[step, instability code, info, step, qpos, qvel, sensordata, kd] at the current
        step (sensors fresh; the instability as :class:`StabilityWatch` latched it)."""
        if self._dirty:
            self._clamp()
            mujoco.mj_forward(self.model, self.data)
            self._dirty = False
        d = self.data
        w = self._watch
        return np.concatenate([[self._steps, w.code, w.info, w.step], d.qpos, d.qvel,
                               d.sensordata, self._kd])

    def _state(self, raw: np.ndarray) -> RobotState:
        stamp = time.monotonic() if not self.lockstep else raw[0] * self.options.timestep_s
        return build_state(self.robot, self.options, self._rng, self.model.nq, self.model.nv,
                           raw, self._thermal.temp_c.copy(), float(stamp))

    # ------------------------------------------------------------------ reset / helpers

    def reset(self, q_rad: Sequence[float] | np.ndarray | None = None,
              root_pos_m: Sequence[float] | np.ndarray | None = None,
              root_quat_wxyz: Sequence[float] | np.ndarray | None = None,
              qvel: Sequence[float] | np.ndarray | None = None) -> None:
        """Put the robot in pose ``q_rad`` (default: the initial pose) with the pelvis at
        ``root_pos_m``/``root_quat_wxyz``, at rest or moving with ``qvel`` (MuJoCo's ``nv``
        generalised velocities: root linear in world, root angular in the pelvis frame, then
        the joints in SDK order). The default orientation is the config's; the
        default position is the config's x, y with the height that puts the lowest sole point
        on the floor (0.7842 m in the default pose). Pushes and in-flight commands are
        dropped; the motors keep their current command. Time keeps running. An emulator
        halted by an instability (:mod:`~rbfm_sdk.hal.mujoco_stability`) runs again from
        this pose."""
        if self.data is None:
            raise HalError("mujoco: reset() before connect()")
        q = self._q0 if q_rad is None else checked_q(self.robot, q_rad, "reset.q_rad")
        pos, quat, vel = checked_root(self.robot, self.model.nv, root_pos_m, root_quat_wxyz,
                                      qvel)
        with self.lock:
            if root_pos_m is None:
                pos = pos.copy()
                pos[2] = feet_on_floor_z(self.model, self.data, self._sole_geoms, q, quat)
            self.data.qpos[:] = np.concatenate([pos, quat, q])
            self.data.qvel[:] = vel
            self.data.qacc_warmstart[:] = 0.0
            self._watch.clear()  # a chosen pose: physics again, if it had halted
            self._pushes.clear()
            self._pending.clear()  # commands still in flight (command latency) are dropped
            self._history.clear()
            self._dirty = True

    def _initial_q(self) -> np.ndarray:
        if self.options.initial_q_rad is None:
            return self.robot.default_q.copy()
        return checked_q(self.robot, self.options.initial_q_rad, "mujoco.initial_q_rad")

    def _body_id(self, name: str) -> int:
        return body_id(self.model, name)

    def _check_thread(self) -> None:
        error = self._pacer.error if self._pacer is not None else None
        if error is not None:
            raise HalError(f"mujoco: the real-time physics thread died: {error!r}") from error

    # ------------------------------------------------------------------ real time

    def _realtime_step(self) -> None:
        with self.lock:
            self._run_steps(1)
        self._sync_viewer()

    def realtime_stats(self) -> RealtimeStats:
        """Pacing so far (real-time mode only): real-time factor and step lateness."""
        if self._pacer is None:
            raise HalError("mujoco: realtime_stats() needs lockstep=False (and connect())")
        return self._pacer.stats()

    # ------------------------------------------------------------------ viewing

    def _sync_viewer(self) -> None:
        if self._viewer is not None and self._viewer.due():
            with self.lock:
                self._viewer.sync()

    def render_frame(self, width: int = 320, height: int = 240,
                     markers: Sequence[np.ndarray] = ()) -> np.ndarray:
        """An offscreen RGB frame (height, width, 3) uint8 from a camera tracking the pelvis,
        with an orange 3 cm sphere at each of ``markers`` (world points, e.g. a reaching
        target). Needs a GL backend: set ``MUJOCO_GL=egl`` (or osmesa) before mujoco is
        imported."""
        self._require_connected("render_frame")
        try:
            if self._video is None or self._video.size != (width, height):
                self._video = VideoCamera(self.model, self._pelvis, width, height)
            with self.lock:
                if self._dirty:
                    mujoco.mj_forward(self.model, self.data)
                    self._dirty = False
                self._video.update(self.data)
            return self._video.render(markers)
        except Exception as exc:
            raise HalError(f"mujoco.render_frame: no GL context ({exc}); set MUJOCO_GL=egl "
                           "or osmesa before importing mujoco") from exc
