"""The safety supervisor: the operating mode, fault detection and the last filter before
the HAL.

Modes::

    PASSIVE ──engage──► RAMP ──ramp done──► HOLD ──reference──► ACTIVE
                                             ▲  ◄──starvation / planner failure──┘
    any ──stop──► STOPPING ──ramp done──► DAMPING        any ──fault──► DAMPING

* PASSIVE and DAMPING send damping (kp 0, kd from the config's damping mode).
* RAMP, HOLD and STOPPING follow a jerk-limited ramp to the default pose with the
  config's standby gains (ruckig, :mod:`rbfm_sdk.ramp`).
* ACTIVE sends the tracker's targets with the tracker's gains.

Faults that end in DAMPING at once: fall (pelvis at or below ``safety.fall_height_m`` or
tilt above ``safety.tilt_max_rad``), non-finite state, a motor above
``safety.motor_temp_enter_c`` (decided here from the state's temperatures, for every backend;
engaging is refused while one is above ``safety.motor_temp_exit_c``), fatal fault flags (motor
error, bus-off, over-temperature, a foreign commander, a motor marked missing), joint velocity above
``joint_velocity_factor × dq_max``, non-finite tracker output, a failed HAL write. HAL state
that is missing (read timeout) or stale is tolerated, re-sending the previous command, until it
is older than ``safety.stale_state_s``; then it is a fault. Planner starvation (no reference for the
tick) sends ACTIVE to HOLD; if it lasts ``starvation_damping_s`` the supervisor damps.

Every command is clamped to the joint limits (position, velocity, feed-forward torque).
Every transition is reported through ``emit("state", ...)`` with its reason.

The :class:`Watchdog` lives outside the loop's thread: the loop beats it once per tick; when
no beat came for ``SupervisorConfig.watchdog_ticks`` control periods while the loop's thread
is blocked (the tracker, a hook or the loop hangs), or for ``watchdog_busy_s`` whatever it
does, it damps through the backend (:meth:`RobotBackend.damp`, latched), and the
loop, if it ever comes back, faults with ``watchdog``.
"""

from __future__ import annotations

import collections
import enum
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from rbfm_sdk import config_checks as check
from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.falls import is_fallen
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

FATAL_FLAGS = (Fault.NON_FINITE | Fault.MOTOR_ERROR | Fault.BUS_OFF | Fault.OVER_TEMPERATURE
               | Fault.FOREIGN_COMMANDER | Fault.MOTOR_MISSING)
Emit = Callable[..., None]  # emit(kind, tick, **fields)
NO_IMU_MESSAGE = ("the backend has no IMU source (placeholder orientation): a fall could not "
                  "be detected, so the robot may not leave PASSIVE")


class Mode(enum.IntEnum):
    PASSIVE = 0
    RAMP = 1
    HOLD = 2
    ACTIVE = 3
    STOPPING = 4
    DAMPING = 5


class FaultKind(enum.StrEnum):
    FALL = "fall"
    NON_FINITE_STATE = "non_finite_state"
    FAULT_FLAGS = "fault_flags"
    JOINT_VELOCITY = "joint_velocity"
    STALE_STATE = "stale_state"
    NON_FINITE_ACTION = "non_finite_action"
    HAL_WRITE = "hal_write"
    PLANNER_STARVATION = "planner_starvation"
    WATCHDOG = "watchdog"
    OVER_TEMPERATURE = "over_temperature"
    NO_IMU = "no_imu"
    LOCALIZATION_LOST = "localization_lost"
    EMULATOR_UNSTABLE = "emulator_unstable"  # the simulator's physics broke down (hal)


class JointRampLike(Protocol):
    """A jerk-limited joint ramp (:class:`rbfm_sdk.ramp.JointRamp`)."""

    def start(self, q: np.ndarray, dq: np.ndarray, q_target: np.ndarray) -> Any: ...

    def step(self) -> Any: ...


_FLOAT_MAX = float(np.finfo(np.float64).max)


def _bounded(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """``np.clip(np.nan_to_num(x), lo, hi)`` as a new float64 array, without their
    per-call overhead: NaN → 0 → clamped, ±inf → the bound."""
    out = np.minimum(x, hi, dtype=np.float64)  # NaN stays NaN here...
    np.maximum(out, lo, out=out)
    nan = np.isnan(out)
    if nan.any():  # ...and becomes 0, clamped, as nan_to_num + clip make it
        out[nan] = np.broadcast_to(np.minimum(np.maximum(0.0, lo), hi), out.shape)[nan]
    return out


@dataclass(frozen=True, kw_only=True)
class SupervisorConfig:
    """``starvation_damping_s``: how long HOLD may wait for a plan after starvation or a
    planner failure before damping. ``root_lost_damping_s``: how long the pelvis pose may be
    *held* (``RootPose.held``: the localisation lost the pelvis and repeats its last pose)
    once it was seen, before the supervisor damps (``localization_lost``); meanwhile the
    loop goes on with the held pose (a 1 s dropout of every tracker rides through, as
    reaching expects). ``require_imu``: states without an IMU source
    (``RobotState.imu`` False: no tilt, so no fall detection where the pelvis height is
    unknown too) may not leave PASSIVE; in an active mode they are a fault (``no_imu``) —
    switch it off only for a robot bolted to a stand. ``watchdog_ticks``: control periods
    without a finished tick, the loop's thread blocked (a hang that waits), before the
    :class:`Watchdog` damps (0: no watchdog); ``watchdog_busy_s``: the bound whatever the
    thread does (a spinning loop, or a machine too loaded to run it: a healthy real-time run
    on this project's shared 2-core machine had 270 ms between ticks, and a damping is a
    collapse, not a pause). It runs in real time, and in lockstep only with
    ``watchdog_in_lockstep`` (simulated time stands still while a lockstep loop hangs, and a
    lockstep tick may legitimately wait for the planner)."""

    starvation_damping_s: float = 1.0
    root_lost_damping_s: float = 1.5
    require_imu: bool = True  # refuse to leave PASSIVE on states without an IMU source
    watchdog_ticks: float = 3.0
    watchdog_busy_s: float = 0.5
    watchdog_in_lockstep: bool = False

    def __post_init__(self) -> None:
        name = "SupervisorConfig"
        for field in ("starvation_damping_s", "root_lost_damping_s", "watchdog_busy_s"):
            check.real(name, field, getattr(self, field), lo=0.0, lo_open=True)
        if check.real(name, "watchdog_ticks", self.watchdog_ticks, lo=0.0) != 0.0:
            if self.watchdog_ticks < 1:
                raise check.FieldError(name, "watchdog_ticks", self.watchdog_ticks,
                                       "must be 0 (off) or a finite number >= 1")
        check.flag(name, "require_imu", self.require_imu)
        check.flag(name, "watchdog_in_lockstep", self.watchdog_in_lockstep)


def _default_ramp(robot: RobotConfig) -> JointRampLike:
    from rbfm_sdk.ramp import JointRamp  # lazy: ruckig only when used

    return JointRamp(robot)


class Supervisor:
    """See the module docstring. ``ramp_factory(robot)`` builds the ramp (default: the
    ruckig :class:`rbfm_sdk.ramp.JointRamp`)."""

    def __init__(
        self,
        robot: RobotConfig,
        config: SupervisorConfig | None = None,
        *,
        emit: Emit | None = None,
        ramp_factory: Callable[[RobotConfig], JointRampLike] = _default_ramp,
    ) -> None:
        self.robot = robot
        self.config = config if config is not None else SupervisorConfig()
        self._emit = emit if emit is not None else (lambda *a, **k: None)
        self._ramp = ramp_factory(robot)
        self.mode = Mode.PASSIVE
        self.tick = -1
        self.faults = 0
        self.falls = 0
        self.clamped = 0  # joints clamped in the last command
        self.entered_active = False  # True on the tick ACTIVE was (re-)entered
        self.stop_reason = ""
        self._dt = robot.control_dt_s
        self._dq_limit = robot.dq_max * robot.safety.joint_velocity_factor
        self._starve_ticks = max(1, round(self.config.starvation_damping_s / self._dt))
        self._hold_since = -1  # tick HOLD was entered because of starvation/failure
        self._last_fresh_s: float | None = None
        self._last_cmd: JointCommand | None = None
        self._ramp_q = robot.default_q.copy()
        self._ramp_done = False
        self._stop_requested = False
        self._tracker_engaged = False  # ACTIVE was reached: the tracker has a history
        self.ramp_serial = 0  # counts ramps started (a new ramp restarts its reference)
        self.on_hold: Callable[[], None] | None = None  # e.g. clear the chunk buffer
        self._refused = False  # engage_refused was reported
        self._root_seen = False  # a pelvis pose that was not held (localisation anchored)
        self._root_held_since = -1  # tick the pelvis pose started being held
        self._root_lost_ticks = max(1, round(self.config.root_lost_damping_s / self._dt))

    # ------------------------------------------------------------------ transitions

    def _to(self, mode: Mode, reason: str) -> None:
        if mode is self.mode:
            return
        self._emit("state", self.tick, **{"from": self.mode.name, "to": mode.name,
                                          "reason": reason})
        self.mode = mode
        self.entered_active = mode is Mode.ACTIVE
        self._tracker_engaged |= self.entered_active

    def _fault(self, kind: FaultKind, detail: str) -> None:
        self.faults += 1
        if kind is FaultKind.FALL:
            self.falls += 1
        self._emit("fault", self.tick, fault=kind.value, detail=detail, mode=self.mode.name)
        self._to(Mode.DAMPING, f"{kind.value}: {detail}")

    def engage(self, state: RobotState) -> None:
        """PASSIVE → RAMP: start the ramp from the measured pose to the default pose; refused
        (stays PASSIVE, emits ``engage_refused`` once) while a motor is above
        ``safety.motor_temp_exit_c`` (the over-temperature hysteresis)."""
        hot = np.flatnonzero(np.asarray(state.motor_temp_c) > self.robot.safety.motor_temp_exit_c)
        why = ""
        if hot.size:
            j = int(hot[0])
            why = (f"{self.robot.joint_names[j]} at {state.motor_temp_c[j]:.1f} °C, above "
                   f"motor_temp_exit_c {self.robot.safety.motor_temp_exit_c} °C")
        elif self.config.require_imu and not state.imu:
            why = NO_IMU_MESSAGE
        if self.mode is Mode.PASSIVE and why:
            if not self._refused:
                self._refused = True
                self._emit("engage_refused", self.tick, detail=why)
            return
        if self.mode is Mode.PASSIVE:
            self._start_ramp(state.q_rad, state.dq_rad_s)
            self._to(Mode.RAMP, "engaged")

    def request_stop(self, reason: str, state: RobotState | None) -> None:
        """Any running mode → STOPPING (ramp to the default pose, then damping)."""
        if self.mode in (Mode.DAMPING, Mode.STOPPING):
            return
        self._stop_requested = True
        self.stop_reason = reason
        if self.mode is Mode.PASSIVE:
            self._to(Mode.DAMPING, reason)
            return
        self._start_ramp_from_last(state)
        self._to(Mode.STOPPING, reason)

    def planner_failed(self, detail: str, state: RobotState | None) -> None:
        """A planner failure: ACTIVE → HOLD (a fresh plan brings it back); in HOLD it starts
        the starvation timer."""
        self._emit("planner_failure", self.tick, detail=detail, mode=self.mode.name)
        if self.mode is Mode.ACTIVE:
            self._enter_hold(f"planner failure: {detail}", state)
        elif self.mode is Mode.HOLD and self._hold_since < 0:
            self._hold_since = self.tick  # waiting for a first plan that may never come

    def _enter_hold(self, reason: str, state: RobotState | None) -> None:
        self._start_ramp_from_last(state)
        self._hold_since = self.tick
        self._to(Mode.HOLD, reason)
        if self.on_hold is not None:
            self.on_hold()  # a later ACTIVE starts from a fresh plan, never an old one

    def watchdog_tripped(self, detail: str) -> None:
        """The watchdog damped while the loop hung: a fault (the backend is latched already)."""
        if self.mode is not Mode.DAMPING:
            self._fault(FaultKind.WATCHDOG, detail)

    def tracker_failed(self, detail: str) -> None:
        """The tracker raised or returned a wrong shape: a fault, like non-finite output."""
        self._fault(FaultKind.NON_FINITE_ACTION, detail)

    @property
    def wants_plans(self) -> bool:
        """Whether the loop should keep the chunk buffer filled."""
        return self.mode in (Mode.HOLD, Mode.ACTIVE) and not self._stop_requested

    @property
    def tracks_ramp(self) -> bool:
        """HOLD and STOPPING after ACTIVE: the tracker keeps balancing the robot (holding
        the pose the ramp starts from; the ramp still times STOPPING → DAMPING). A joint PD
        alone did not keep the emulated G1 upright from mid-motion poses: all 4 demo runs
        fell in STOPPING. Before the tracker was ever engaged (start-up RAMP/HOLD, robot at
        rest) the ramp is sent as plain PD."""
        return self._tracker_engaged and self.mode in (Mode.HOLD, Mode.STOPPING)

    @property
    def ramp_q(self) -> np.ndarray:
        """The ramp's latest joint targets (its start pose right after a ramp starts)."""
        return self._ramp_q

    @property
    def terminal(self) -> bool:
        return self.mode is Mode.DAMPING

    # ------------------------------------------------------------------ per tick

    def begin_tick(self, tick: int) -> None:
        self.tick = tick
        self.entered_active = False

    def check_state(self, state: RobotState | None, now_s: float) -> bool:
        """Fault checks on this tick's HAL state (``None``: the read timed out). Returns
        whether the state is fresh and usable; may switch to DAMPING."""
        if self.mode is Mode.DAMPING:
            return state is not None and state.finite
        fresh = state is not None and Fault.STALE not in state.faults
        if state is not None and state.faults and Fault.EMULATOR_UNSTABLE in state.faults:
            self._fault(FaultKind.EMULATOR_UNSTABLE, state.fault_detail or "physics unstable")
            return False
        if state is not None and state.finite and self._too_hot(state):
            return False
        if state is not None and (not state.finite or state.faults & FATAL_FLAGS):
            kind = FaultKind.NON_FINITE_STATE if not state.finite else FaultKind.FAULT_FLAGS
            self._fault(kind, f"flags {state.faults!r} joints {state.fault_joints}")
            return False
        if fresh:
            assert state is not None
            self._last_fresh_s = state.timestamp_s
        last = self._last_fresh_s
        if last is not None and now_s - last > self.robot.safety.stale_state_s + 1e-9:
            self._fault(FaultKind.STALE_STATE, f"no fresh HAL state for {now_s - last:.3f} s "
                        f"(limit {self.robot.safety.stale_state_s} s)")
            return False
        if not fresh:
            return False
        assert state is not None
        return self._check_fresh(state)

    def _too_hot(self, state: RobotState) -> bool:
        """The over-temperature decision, from the state's temperatures and the config."""
        limit = self.robot.safety.motor_temp_enter_c
        hot = np.flatnonzero(np.asarray(state.motor_temp_c) > limit)
        if not hot.size:
            return False
        names = ", ".join(f"{self.robot.joint_names[i]} {state.motor_temp_c[i]:.1f} °C"
                          for i in hot)
        self._fault(FaultKind.OVER_TEMPERATURE, f"{names} (limit {limit} °C)")
        return True

    def _check_fresh(self, state: RobotState) -> bool:
        s = self.robot.safety
        if (self.config.require_imu and not state.imu
                and self.mode not in (Mode.PASSIVE, Mode.DAMPING)):
            self._fault(FaultKind.NO_IMU, NO_IMU_MESSAGE)
            return False
        tilt = float(math3d.tilt(state.imu_quat_wxyz))
        z = float(state.root.pos_m[2]) if state.root is not None else np.inf
        if is_fallen(z, s.fall_height_m, tilt_rad=tilt, tilt_max_rad=s.tilt_max_rad):
            self._fault(FaultKind.FALL, f"pelvis z {z:.3f} m (min {s.fall_height_m}), "
                        f"tilt {tilt:.3f} rad (max {s.tilt_max_rad})")
            return False
        over = np.abs(state.dq_rad_s) > self._dq_limit
        if np.any(over):
            i = int(np.flatnonzero(over)[0])
            self._fault(FaultKind.JOINT_VELOCITY,
                        f"{self.robot.joint_names[i]} |dq| = {abs(state.dq_rad_s[i]):.3g} rad/s "
                        f"> {self._dq_limit[i]:.3g}")
            return False
        return True

    def root_status(self, held: bool) -> None:
        """The pelvis pose of this tick's fresh state: ``held`` (localisation lost, last pose
        repeated) for ``root_lost_damping_s`` after it was once seen is a fault. Held poses
        before the first real one (the world frame is not anchored yet) do not count."""
        if not held:
            self._root_seen = True
            if self._root_held_since >= 0:
                self._emit("localization_recovered", self.tick,
                           after_s=round((self.tick - self._root_held_since) * self._dt, 3))
                self._root_held_since = -1
            return
        if not self._root_seen or self.mode in (Mode.PASSIVE, Mode.DAMPING):
            return
        if self._root_held_since < 0:
            self._root_held_since = self.tick
            self._emit("localization_lost", self.tick, mode=self.mode.name)
        elif self.tick - self._root_held_since >= self._root_lost_ticks:
            self._fault(FaultKind.LOCALIZATION_LOST,
                        f"pelvis pose held (localisation lost) for "
                        f"{(self.tick - self._root_held_since) * self._dt:.2f} s "
                        f"(limit {self.config.root_lost_damping_s} s)")

    def update_reference(self, have_reference: bool, state: RobotState | None) -> None:
        """Mode changes driven by the chunk buffer: HOLD ↔ ACTIVE, starvation."""
        if self.mode is Mode.ACTIVE and not have_reference:
            self._emit("starvation", self.tick)
            self._enter_hold("planner starvation: no reference for this tick", state)
        elif self.mode is Mode.HOLD and have_reference and not self._stop_requested:
            self._hold_since = -1
            self._to(Mode.ACTIVE, "reference available")
        elif (self.mode is Mode.HOLD and self._hold_since >= 0
              and self.tick - self._hold_since >= self._starve_ticks):
            self._fault(FaultKind.PLANNER_STARVATION,
                        f"no plan for {self.config.starvation_damping_s} s in HOLD")

    def command(self, state: RobotState | None, fresh: bool, q_track: np.ndarray | None,
                kp: np.ndarray | None = None, kd: np.ndarray | None = None) -> JointCommand:
        """This tick's command for the current mode, clamped to the joint limits.
        ``q_track`` (with the tracker's ``kp``/``kd``) is used in ACTIVE, and in HOLD /
        STOPPING while :attr:`tracks_ramp` (the ramp still sets the pace and the end)."""
        r = self.robot
        q_meas = state.q_rad if state is not None else None
        if self.mode in (Mode.PASSIVE, Mode.DAMPING):
            cmd = JointCommand.damping(r, q_meas)
        elif not fresh and self._last_cmd is not None:
            cmd = self._last_cmd  # state missing/stale but young: repeat the last command
        elif self.mode is Mode.ACTIVE:
            if q_track is None or not np.all(np.isfinite(q_track)):
                self._fault(FaultKind.NON_FINITE_ACTION, "tracker output is not finite")
                return self.command(state, fresh, None)
            cmd = JointCommand.position(r, q_track, kp, kd)
        else:
            q_ramp = self._ramp_step()
            if self.tracks_ramp and q_track is not None and np.all(np.isfinite(q_track)):
                cmd = JointCommand.position(r, q_track, kp, kd)
            else:
                cmd = JointCommand.position(r, q_ramp)
            if self._ramp_done:
                self._on_ramp_done()
        cmd = self.clamp(cmd)
        self._last_cmd = cmd
        return cmd

    def write_failed(self, detail: str) -> None:
        self._fault(FaultKind.HAL_WRITE, detail)

    # ------------------------------------------------------------------ helpers

    def clamp(self, cmd: JointCommand) -> JointCommand:
        """Clamp positions, velocities and feed-forward torques into the limits, and the
        gains to >= 0 (new arrays; the command's own are left as they are). A NaN reads as
        0 (then clamped: NaN positions are caught as faults before this), an infinity as
        its bound. ``np.minimum`` / ``np.maximum`` rather than ``np.clip`` / ``nan_to_num``:
        the same result at about a fifth of the cost on 29 joints, every tick."""
        r = self.robot
        q = _bounded(cmd.q_rad, r.q_min, r.q_max)
        dq = _bounded(cmd.dq_rad_s, -r.dq_max, r.dq_max)
        tau = _bounded(cmd.tau_ff_nm, -r.tau_max, r.tau_max)
        kp = _bounded(cmd.kp_nm_per_rad, 0.0, _FLOAT_MAX)
        kd = _bounded(cmd.kd_nm_s_per_rad, 0.0, _FLOAT_MAX)
        self.clamped = int(np.count_nonzero(q != cmd.q_rad))
        return JointCommand(q_rad=q, dq_rad_s=dq, kp_nm_per_rad=kp, kd_nm_s_per_rad=kd,
                            tau_ff_nm=tau)

    def _start_ramp_from_last(self, state: RobotState | None) -> None:
        if self._last_cmd is not None and self.mode is not Mode.PASSIVE:
            q = self._last_cmd.q_rad
        elif state is not None and state.finite:
            q = state.q_rad
        else:
            q = self.robot.default_q
        dq = state.dq_rad_s if state is not None and state.finite else np.zeros_like(q)
        self._start_ramp(q, dq)

    def _start_ramp(self, q: np.ndarray, dq: np.ndarray) -> None:
        q0 = np.clip(np.asarray(q, dtype=np.float64), self.robot.q_min, self.robot.q_max)
        self._ramp.start(q0, np.clip(dq, -self.robot.dq_max, self.robot.dq_max),
                         self.robot.default_q.copy())
        self._ramp_q = q0
        self._ramp_done = False
        self.ramp_serial += 1

    def _ramp_step(self) -> np.ndarray:
        if not self._ramp_done:
            out = self._ramp.step()
            q, done = _ramp_output(out)
            self._ramp_q = np.asarray(q, dtype=np.float64)
            self._ramp_done = done
        return self._ramp_q

    def _on_ramp_done(self) -> None:
        if self.mode is Mode.RAMP:
            self._to(Mode.HOLD, "ramp to the default pose done")
        elif self.mode is Mode.STOPPING:
            self._to(Mode.DAMPING, f"stopped: {self.stop_reason}")


# (need_state) -> (loop thread CPU s, runnable); the run state is read only when asked
LoopProbe = Callable[[bool], tuple[float, bool]]


class Watchdog:
    """Damps ``backend`` when the control loop stops finishing ticks. The loop calls
    :meth:`beat` at the end of every tick; a thread of its own checks every ``poll_s``
    (default ``bound_s / 6``) and calls ``backend.damp()`` (retried until it is sent, and
    emits ``watchdog``) when no beat came

    * for ``bound_s`` while the loop's thread is **blocked**: it is not runnable and used
      (almost) no CPU over the last ``bound_s`` — a tracker or hook that waits forever, a
      deadlock (so at most ~2 ``bound_s`` after the last beat); or
    * for ``busy_bound_s`` (default ``10 × bound_s``) whatever it does: a loop that spins, or a
      machine too loaded to run it.

    The split keeps a slow tick on a loaded machine (a runnable loop thread that gets little
    CPU: 270 ms gaps measured on this project's shared 2-core machine) from being damped as a
    hang, while a hang that sleeps is damped after ``bound_s``. ``probe(need_state)`` reports
    the loop thread's CPU time and, when ``need_state`` (only once a beat is ``bound_s``
    late: the ``/proc`` read costs ~56 µs a poll), whether it is runnable (default: the
    thread that beat first, from its CPU clock and ``/proc``; where unavailable, every thread
    counts as blocked). A poll that comes more than 3 polls late (this thread was stalled,
    perhaps with the whole process: a loop frozen with it used no CPU and looks blocked)
    judges the blocked bound only if the beat was already ``bound_s`` old at the poll before
    — a hang that began before the stall; on a machine so loaded that every poll is late the
    blocked bound then trips one poll later, not at the busy bound. The busy bound it judges
    always. Armed by the first beat; :meth:`stop` ends the thread."""

    def __init__(self, backend: RobotBackend, bound_s: float, *, emit: Emit | None = None,
                 poll_s: float | None = None, busy_bound_s: float | None = None,
                 probe: LoopProbe | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if not bound_s > 0:
            raise ValueError(f"Watchdog.bound_s = {bound_s}: must be > 0")
        self.backend, self.bound_s = backend, bound_s
        self.busy_bound_s = busy_bound_s if busy_bound_s is not None else 10 * bound_s
        self._poll_s = poll_s if poll_s is not None else bound_s / 6
        self._emit = emit if emit is not None else (lambda *a, **k: None)
        self._monotonic = monotonic
        self._probe = probe
        self._cpu: collections.deque[tuple[float, float]] = collections.deque(maxlen=256)
        self._beat_s: float | None = None
        self._polled_s = monotonic()
        self._tick = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.tripped: str | None = None  # why it damped
        self.tripped_after_s: float | None = None  # time from the last beat to the damping
        self.damp_sent = False

    def start(self) -> Watchdog:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="rbfm-watchdog", daemon=True)
            self._thread.start()
        return self

    def beat(self, tick: int) -> None:
        if self._probe is None:
            self._probe = _thread_probe()
        self._tick = tick
        self._beat_s = self._monotonic()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None

    def _run(self) -> None:
        self._polled_s = self._monotonic()
        while not self._stop.wait(self._poll_s):
            if self.check(self._monotonic()):
                return

    def check(self, now_s: float) -> bool:
        """One poll at ``now_s`` (the thread's, exposed for tests); returns whether the
        watchdog is done (damping sent)."""
        previous_s = self._polled_s
        overslept = now_s - previous_s > 3 * self._poll_s
        self._polled_s = now_s
        if self.damp_sent:
            return True
        beat, probe = self._beat_s, self._probe
        if beat is None or probe is None:
            return False
        late = now_s - beat
        cpu_s, runnable = probe(late > self.bound_s)
        self._cpu.append((now_s, cpu_s))
        if self.tripped is None:
            why = None
            if late > self.busy_bound_s:
                why = f"busy bound {self.busy_bound_s * 1e3:.0f} ms"
            elif (late > self.bound_s and not runnable and self._idle(now_s, cpu_s)
                  and (not overslept or previous_s - beat > self.bound_s)):
                why = f"bound {self.bound_s * 1e3:.0f} ms, the loop's thread blocked"
            if why is not None:
                self.tripped = (f"no control tick finished for {late * 1e3:.0f} ms after tick "
                                f"{self._tick} ({why})")
                self.tripped_after_s = late
        if self.tripped is not None:
            self.damp_sent = self.backend.damp(f"watchdog: {self.tripped}")
            if self.damp_sent:
                self._emit("watchdog", self._tick, detail=self.tripped,
                           after_s=round(self._monotonic() - beat, 4))
        return self.damp_sent

    def _idle(self, now_s: float, cpu_s: float) -> bool:
        """The loop's thread used < 20 µs of CPU over the last ``bound_s`` (polled): a thread
        blocked on a lock, an event or a sleep uses none, while one waiting for the GIL wakes
        every 5 ms switch interval (measured ~1.5 µs of CPU per ms here)."""
        since = now_s - self.bound_s
        old = [c for t, c in self._cpu if t <= since]
        return bool(old) and cpu_s - old[-1] < 2e-5


def _thread_probe() -> LoopProbe:
    """The calling thread's CPU time and run state, readable from any thread; where the
    platform has no per-thread CPU clock, a probe that calls the thread idle and blocked."""
    try:
        clock = time.pthread_getcpuclockid(threading.get_ident())
        time.clock_gettime(clock)
    except (AttributeError, OSError):
        return lambda need_state: (0.0, False)
    stat = f"/proc/self/task/{threading.get_native_id()}/stat"

    def probe(need_state: bool) -> tuple[float, bool]:
        runnable = False
        if need_state:
            try:
                with open(stat) as f:
                    runnable = f.read().rpartition(")")[2].split()[0] == "R"
            except (OSError, IndexError):
                pass
        try:
            return time.clock_gettime(clock), runnable
        except OSError:  # the thread is gone
            return 0.0, False

    return probe


def _ramp_output(out: Any) -> tuple[np.ndarray, bool]:
    """Normalise a ramp's ``step()`` result: ``(q, done)``, a tuple starting with ``q`` and
    ending with ``done``, or an object with ``q``/``q_rad`` and ``done``/``finished``."""
    if isinstance(out, tuple):
        return np.asarray(out[0]), bool(out[-1])
    q = getattr(out, "q_rad", getattr(out, "q", None))
    done = getattr(out, "done", getattr(out, "finished", False))
    if q is None:
        raise TypeError(f"ramp.step() returned {type(out).__name__}; expected (q, done)")
    return np.asarray(q), bool(done)
