"""The ``mujoco`` backend: the G1 emulator (the SDK's default backend).

The motor driver's law ``tau = clip(kp(q* − q) + kd(dq* − dq) + tau_ff, ±tau_max)`` is evaluated
by MuJoCo at **every physics step** (see :mod:`rbfm_sdk.g1_model`): an affine ``general``
actuator per joint carries ``kp(q* − q) + kd·dq* + tau_ff`` (``biasprm = [0, −kp, 0]``,
``ctrl = kp·q* + kd·dq* + tau_ff``) and the ``−kd·dq`` term is joint damping, which
``implicitfast`` integrates implicitly; before every step the actuator's force range is set to
``±tau_max + kd·dq`` so the *total* torque is clamped to ``±tau_max`` as the driver clamps it.
(The single-actuator form, ``biasprm = [0, −kp, −kd]``, is implicit only while unsaturated:
in damping mode a wrist moving at 4 rad/s saturates it and limit-cycles at ±25 N·m.)
``tau_est_nm`` is that total torque.

Physics rate: 2 ms (500 Hz) by default. It is the G1's low-level command rate used by
unitree_rl_gym's MuJoCo deploy (sim dt 0.002), ≥ 200 Hz as in the paper, gives 10 PD updates per
20 ms control tick, and keeps the stiffest joint (ankle pitch, kp 300 on ~0.008 kg·m² incl.
armature, ω·dt ≈ 0.4) well inside the stable range; 5 ms also works (``timestep_s``).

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
emulator in its own process behind shared memory, as a real robot is outside the loop's
process; ``process=False`` keeps it a thread of the caller's process (sharing its GIL; on the
2-core machine of issue 14 that cost 14 deadline misses in 10 s). ``MujocoBackend`` itself is
always in-process; lockstep always runs here (sequential and deterministic: no IPC per step).
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.g1_model import DEFAULT_BODIES, ROOT_BODY, build_model, load_body_table
from rbfm_sdk.hal.base import BackendOptions, RobotBackend
from rbfm_sdk.hal.mujoco_realtime import RealtimePacer, RealtimeStats
from rbfm_sdk.hal.mujoco_stability import StabilityWatch, describe, route_warnings
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState, RootPose

MARKER_SIZE = np.array([0.03, 0.0, 0.0])  # render_frame markers: sphere radius (m)
MARKER_RGBA = np.array([1.0, 0.45, 0.1, 1.0], dtype=np.float32)
SKY_RGBA = (0.75, 0.82, 0.9, 1.0)  # render_frame: the fog the floor fades into, the video's sky
RAW_HEAD = 4  # a raw sample's leading words: step, instability code, info and step
_THERMAL_TAU_S = 120.0  # first-order motor thermal time constant (simple model, not measured)
_THERMAL_RISE_C = 60.0  # steady-state rise above ambient at sustained peak torque


@dataclass(frozen=True, kw_only=True)
class ElasticBand:
    """A virtual rope from ``anchor_m`` (world) to ``body``'s centre of mass, as in Unitree's
    simulator: force ``k·(d − L) − c·v`` along the rope, pulling only when ``d > L``."""

    body: str = "torso_link"
    anchor_m: tuple[float, float, float] = (0.0, 0.0, 3.0)
    rest_length_m: float = 0.0
    stiffness_n_per_m: float = 200.0
    damping_n_s_per_m: float = 100.0


@dataclass(frozen=True, kw_only=True)
class MujocoOptions(BackendOptions):
    """Emulator options. Noise values are standard deviations; latencies round to steps."""

    timestep_s: float = 0.002
    lockstep: bool = True
    elastic_band: ElasticBand | None = None
    q_noise_rad: float = 0.0
    dq_noise_rad_s: float = 0.0
    gyro_noise_rad_s: float = 0.0
    accel_noise_m_s2: float = 0.0
    quat_noise_rad: float = 0.0
    state_latency_s: float = 0.0
    command_latency_s: float = 0.0
    seed: int = 0
    initial_q_rad: Sequence[float] | None = None  # default: the config's standing pose
    initial_root_pos_m: Sequence[float] | None = None  # default: the config's
    initial_root_quat_wxyz: Sequence[float] | None = None
    ambient_temp_c: float = 35.0
    thermal_model: bool = True
    viewer: bool = False  # the passive viewer (needs a DISPLAY)
    body_table: str = DEFAULT_BODIES
    process: bool = True  # real time: physics in its own process (False: a thread in this one)

    def __post_init__(self) -> None:
        for name in ("lockstep", "process"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"mujoco.{name} = {getattr(self, name)!r}: must be True or "
                                  "False")
        if not 0 < self.timestep_s <= 0.005:
            raise ConfigError(f"mujoco.timestep_s = {self.timestep_s}: must be in (0, 0.005] "
                              "(physics at >= 200 Hz)")
        for name in ("q_noise_rad", "dq_noise_rad_s", "gyro_noise_rad_s", "accel_noise_m_s2",
                     "quat_noise_rad", "state_latency_s", "command_latency_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"mujoco.{name} = {value}: must be a finite number >= 0")


@dataclass
class _Push:
    body_id: int
    force_n: np.ndarray
    end_step: int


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
        self._pushes: list[_Push] = []
        self._pending: collections.deque[tuple[int, JointCommand]] = collections.deque()
        self._history: collections.deque[tuple[int, np.ndarray]] = collections.deque()
        self._dirty = True
        self._pacer: RealtimePacer | None = None
        self._viewer: Any = None
        self._renderer: Any = None

    # ------------------------------------------------------------------ lifecycle hooks

    def _connect(self) -> None:
        route_warnings()  # MuJoCo's messages to logging, not MUJOCO_LOG.TXT in the cwd
        o = self.options
        self.model = build_model(self.robot, load_body_table(o.body_table), timestep_s=o.timestep_s)
        self.data = mujoco.MjData(self.model)
        self._rng = np.random.default_rng(o.seed)
        self._temp = np.full(self.robot.n_joints, o.ambient_temp_c)
        self._lat_cmd = int(round(o.command_latency_s / o.timestep_s))
        self._lat_state = int(round(o.state_latency_s / o.timestep_s))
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
            self._open_viewer()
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
        for res in (self._viewer, self._renderer):
            if res is not None:
                res.close()
        self._viewer = self._renderer = None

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
                self._record_history()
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
            xfrc[self._band_body, :3] += self._band_force()

    def _band_force(self) -> np.ndarray:
        band = self._band
        assert band is not None
        rope = np.asarray(band.anchor_m) - self.data.xipos[self._band_body]
        dist = float(np.linalg.norm(rope))
        if dist <= band.rest_length_m or dist < 1e-9:
            return np.zeros(3)
        u = rope / dist
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY,
                                 self._band_body, vel, 0)
        along = float(u @ vel[3:])
        return (band.stiffness_n_per_m * (dist - band.rest_length_m)
                - band.damping_n_s_per_m * along) * u

    def _heat(self, dt_s: float) -> None:
        if not self.options.thermal_model:
            return
        # the motor's torque: the actuator's part and the implicit kd·dq part (g1_model),
        # which the driver clamps to ±tau_max, so the model saturates at ambient + rise
        tau = self.data.actuator_force - self._kd * self._joint_qvel
        load = np.minimum(np.abs(tau) / self._tau_max, 1.0) ** 2
        target = self.options.ambient_temp_c + _THERMAL_RISE_C * load
        # the exact first-order step: never past the target, whatever dt_s
        self._temp += (target - self._temp) * -math.expm1(-dt_s / _THERMAL_TAU_S)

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
            self._pushes.append(_Push(self._body_id(body_name), force, self._steps + steps))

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
                return self._delayed()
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
        return self._temp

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

    def _record_history(self) -> None:
        self._history.append((self._steps, self._raw()))
        while len(self._history) > self._lat_state + 1:
            self._history.popleft()

    def _delayed(self) -> np.ndarray:
        target = self._steps - self._lat_state
        for step, raw in self._history:
            if step >= target:
                return raw
        return self._history[-1][1]

    def _state(self, raw: np.ndarray) -> RobotState:
        stamp = time.monotonic() if not self.lockstep else raw[0] * self.options.timestep_s
        return build_state(self.robot, self.options, self._rng, self.model.nq, self.model.nv,
                           raw, self._temp.copy(), float(stamp))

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
        q = self._q0 if q_rad is None else self._checked_q(q_rad, "reset.q_rad")
        quat = np.asarray(self.robot.initial_root_quat_wxyz if root_quat_wxyz is None
                          else root_quat_wxyz, dtype=np.float64)
        pos = np.asarray(self.robot.initial_root_pos_m if root_pos_m is None else root_pos_m,
                         dtype=np.float64)
        if pos.shape != (3,) or quat.shape != (4,) or not np.isfinite([*pos, *quat]).all():
            raise HalError("mujoco.reset: root_pos_m must be 3 and root_quat_wxyz 4 finite "
                           f"numbers, got {root_pos_m!r}, {root_quat_wxyz!r}")
        quat = quat / np.linalg.norm(quat)
        vel = np.zeros(self.model.nv) if qvel is None else np.asarray(qvel, dtype=np.float64)
        if vel.shape != (self.model.nv,) or not np.isfinite(vel).all():
            raise HalError(f"mujoco.reset: qvel must be {self.model.nv} finite numbers, "
                           f"got shape {vel.shape}")
        with self.lock:
            if root_pos_m is None:
                pos = pos.copy()
                pos[2] = self._feet_on_floor_z(q, quat)
            self.data.qpos[:] = np.concatenate([pos, quat, q])
            self.data.qvel[:] = vel
            self.data.qacc_warmstart[:] = 0.0
            self._watch.clear()  # a chosen pose: physics again, if it had halted
            self._pushes.clear()
            self._pending.clear()  # commands still in flight (command latency) are dropped
            self._history.clear()
            self._dirty = True

    def _feet_on_floor_z(self, q: np.ndarray, quat: np.ndarray) -> float:
        """Pelvis height at which the lowest sole sphere touches the floor plane z = 0."""
        d = self.data
        d.qpos[:] = np.concatenate([[0.0, 0.0, 0.0], quat, q])
        mujoco.mj_kinematics(self.model, d)
        soles = self._sole_geoms
        return float(-(d.geom_xpos[soles, 2] - self.model.geom_size[soles, 0]).min())

    def _initial_q(self) -> np.ndarray:
        if self.options.initial_q_rad is None:
            return self.robot.default_q.copy()
        return self._checked_q(self.options.initial_q_rad, "mujoco.initial_q_rad")

    def _checked_q(self, q_rad: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
        q = np.asarray(q_rad, dtype=np.float64)
        r = self.robot
        if q.shape != (r.n_joints,):
            raise ConfigError(f"{what}: shape {q.shape}, expected ({r.n_joints},) in SDK order")
        bad = ~np.isfinite(q) | (q < r.q_min) | (q > r.q_max)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ConfigError(f"{what}[{i}] ({r.joint_names[i]}) = {q[i]:.6g}: outside "
                              f"[{r.q_min[i]:.6g}, {r.q_max[i]:.6g}]")
        return q

    def _body_id(self, name: str) -> int:
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid <= 0:
            valid = [self.model.body(i).name for i in range(1, self.model.nbody)]
            raise HalError(f"mujoco: no body {name!r}; valid: {', '.join(valid)}")
        return bid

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

    def _open_viewer(self) -> None:
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise HalError("mujoco.viewer = True needs a display (DISPLAY is not set); "
                           "use render_frame() with MUJOCO_GL=egl for headless video")
        import mujoco.viewer

        self._viewer = mujoco.viewer.launch_passive(self.model, self.data)
        self._viewer_synced = 0.0

    def _sync_viewer(self) -> None:
        if self._viewer is not None and time.monotonic() - self._viewer_synced > 1 / 60:
            with self.lock:
                self._viewer.sync()
            self._viewer_synced = time.monotonic()

    def render_frame(self, width: int = 320, height: int = 240,
                     markers: Sequence[np.ndarray] = ()) -> np.ndarray:
        """An offscreen RGB frame (height, width, 3) uint8 from a camera tracking the pelvis,
        with an orange 3 cm sphere at each of ``markers`` (world points, e.g. a reaching
        target). Needs a GL backend: set ``MUJOCO_GL=egl`` (or osmesa) before mujoco is
        imported."""
        self._require_connected("render_frame")
        try:
            if self._renderer is None or (self._renderer.width, self._renderer.height) != (
                    width, height):
                _light_for_video(self.model, width, height)
                self._renderer = mujoco.Renderer(self.model, height, width)
                self._camera = mujoco.MjvCamera()
                self._camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
                self._camera.trackbodyid = self._pelvis
                self._camera.distance, self._camera.azimuth, self._camera.elevation = 3.2, 135, -12
            with self.lock:
                if self._dirty:
                    mujoco.mj_forward(self.model, self.data)
                    self._dirty = False
                self._renderer.update_scene(self.data, camera=self._camera)
            scene = self._renderer.scene
            scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = 1  # a horizon, not a hard edge
            for point in markers:
                if scene.ngeom >= scene.maxgeom:
                    break
                mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                    MARKER_SIZE, np.asarray(point, dtype=np.float64),
                                    np.eye(3).ravel(), MARKER_RGBA)
                scene.ngeom += 1
            return self._renderer.render()
        except Exception as exc:
            raise HalError(f"mujoco.render_frame: no GL context ({exc}); set MUJOCO_GL=egl "
                           "or osmesa before importing mujoco") from exc


def _light_for_video(model: Any, width: int, height: int) -> None:
    """Rendering-only settings of ``model`` (nothing the physics reads): an offscreen buffer
    of at least ``width`` × ``height``, a brighter headlight, and fog that fades the floor's
    far edge into a sky colour (no shadows: the sun is overhead, and they cost 60 % more
    time a 720p frame on a CPU)."""
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    model.vis.headlight.ambient[:] = 0.35
    model.vis.headlight.diffuse[:] = 0.55
    model.vis.headlight.specular[:] = 0.2
    model.vis.rgba.fog[:] = SKY_RGBA
    model.vis.map.fogstart, model.vis.map.fogend = 3.0, 12.0


def build_state(robot: RobotConfig, o: MujocoOptions, rng: np.random.Generator, nq: int,
                nv: int, raw: np.ndarray, temp_c: np.ndarray, stamp_s: float) -> RobotState:
    """The :class:`RobotState` of a raw sample (:meth:`MujocoBackend.sample`) with the
    options' sensor noise drawn from ``rng``; ``temp_c`` becomes the state's (not copied).
    Shared by the in-process backend and the loop's side of the emulator process."""
    n, h = robot.n_joints, RAW_HEAD
    qpos, qvel, sens = raw[h:h + nq], raw[h + nq:h + nq + nv], raw[h + nq + nv:-n]
    kd = raw[-n:]
    quat = sens[3 * n:3 * n + 4]
    if o.quat_noise_rad > 0:
        quat = _perturb(quat, rng.normal(0.0, o.quat_noise_rad, 3))
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, qpos[3:7])
    hot = temp_c > robot.safety.motor_temp_enter_c
    any_hot = bool(hot.any())
    faults = Fault.OVER_TEMPERATURE if any_hot else Fault.NONE
    detail = ""
    if raw[1]:  # the emulator's physics broke down (mujoco_stability): it says what, here
        faults |= Fault.EMULATOR_UNSTABLE
        detail = describe(raw[1], raw[2], raw[3], o.timestep_s, robot.joint_names)
    return RobotState(
        timestamp_s=stamp_s,
        q_rad=sens[:n] + _noise(rng, o.q_noise_rad, n),
        dq_rad_s=sens[n:2 * n] + _noise(rng, o.dq_noise_rad_s, n),
        tau_est_nm=sens[2 * n:3 * n] - kd * sens[n:2 * n],  # actuator + implicit kd part
        imu_quat_wxyz=quat,
        gyro_rad_s=sens[3 * n + 4:3 * n + 7] + _noise(rng, o.gyro_noise_rad_s, 3),
        accel_m_s2=sens[3 * n + 7:3 * n + 10] + _noise(rng, o.accel_noise_m_s2, 3),
        motor_temp_c=temp_c,
        faults=faults,
        fault_joints=tuple(np.flatnonzero(hot).tolist()) if any_hot else (),
        fault_detail=detail,
        root=RootPose(pos_m=qpos[:3].copy(), quat_wxyz=qpos[3:7].copy(),
                      lin_vel_m_s=qvel[:3].copy(),
                      ang_vel_rad_s=rot.reshape(3, 3) @ qvel[3:6], ground_truth=True),
    )


def checked_push(force_n: Sequence[float], duration_s: float) -> np.ndarray:
    """A push's force (3,) N as floats, or a :class:`HalError` naming the bad argument (the
    in-process backend and the emulator process check pushes alike)."""
    force = np.asarray(force_n, dtype=np.float64)
    if force.shape != (3,) or not np.all(np.isfinite(force)):
        raise HalError(f"mujoco.push: force_n must be 3 finite numbers (N), got {force_n!r}")
    if not duration_s > 0:
        raise HalError(f"mujoco.push: duration_s = {duration_s}: must be > 0")
    return force


def _noise(rng: np.random.Generator, std: float, n: int) -> np.ndarray | float:
    return rng.normal(0.0, std, n) if std > 0 else 0.0


def _perturb(quat: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    dq = np.zeros(4)
    mujoco.mju_axisAngle2Quat(dq, rotvec / (np.linalg.norm(rotvec) + 1e-300),
                              float(np.linalg.norm(rotvec)))
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, quat, dq)
    return out
