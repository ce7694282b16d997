"""Stand: ramp to the default pose (ruckig, jerk-limited), hold it with PD, end in damping.

The first runnable path of the SDK (``rbfm-sdk stand``). It works against any backend: in
lockstep (the emulator's default) each control tick advances simulated time by
``robot.control_dt_s``; otherwise ticks follow absolute wall-clock deadlines.

Per tick: read the state, put it through the safety supervisor's checks (a fall — pelvis at
or below ``safety.fall_height_m`` where the backend knows the pelvis height, or IMU tilt above
``safety.tilt_max_rad`` —, NaN, fatal fault flags, joint velocity, staleness: the same checks
as ``rbfm-sdk run``), then send the next ramp sample (or the default pose once the ramp is
done) with the config's standby gains. Whatever happens — a fault, an exception, Ctrl-C — the
last command is damping and the tick log and ``summary.json`` are written.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rbfm_sdk import config_checks as check
from rbfm_sdk import math3d
from rbfm_sdk.errors import HalError
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import JointCommand, RobotState
from rbfm_sdk.ramp import (
    DEFAULT_MAX_ACC_RAD_S2,
    DEFAULT_MAX_JERK_RAD_S3,
    DEFAULT_MAX_VEL_RAD_S,
    JointRamp,
)

#: the longest stand (s): its tick log is preallocated (~0.5 kB a tick)
MAX_DURATION_S = check.MAX_DURATION_S
MAX_VIDEO_FPS = 50.0


@dataclass(frozen=True, kw_only=True)
class StandConfig:
    """``duration_s`` counts from the first tick and includes the ramp (at most
    :data:`MAX_DURATION_S`); the ramp's limits are finite and > 0."""

    duration_s: float = 60.0
    video_fps: float | None = None  # emulator: also write stand.gif (offscreen, MUJOCO_GL=egl)
    max_vel_rad_s: float = DEFAULT_MAX_VEL_RAD_S
    max_acc_rad_s2: float = DEFAULT_MAX_ACC_RAD_S2
    max_jerk_rad_s3: float = DEFAULT_MAX_JERK_RAD_S3

    def __post_init__(self) -> None:
        name = "StandConfig"
        check.real(name, "duration_s", self.duration_s, lo=0.0, hi=MAX_DURATION_S,
                   lo_open=True)
        if self.video_fps is not None:
            check.real(name, "video_fps", self.video_fps, lo=0.0, hi=MAX_VIDEO_FPS,
                       lo_open=True)
        for field in ("max_vel_rad_s", "max_acc_rad_s2", "max_jerk_rad_s3"):
            check.real(name, field, getattr(self, field), lo=0.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class StandSummary:
    """What ``summary.json`` holds. Heights are ``None`` where the backend has no pelvis pose."""

    backend: str
    lockstep: bool
    duration_s: float  # control time covered (ticks × dt)
    wall_s: float
    ticks: int
    ramp_s: float
    min_pelvis_height_m: float | None
    final_pelvis_height_m: float | None
    max_tilt_rad: float
    falls: int
    fell_at_s: float | None
    final_max_joint_error_rad: float
    final_worst_joint: str
    late_ticks: int  # wall-clock mode: ticks that started more than one dt late
    realtime_factor: float | None  # emulator in real-time mode
    ended_in_damping: bool
    stop_reason: str

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)


class _Log:
    """Per-tick arrays, preallocated; written as ``stand_ticks.npz`` by :meth:`save`."""

    def __init__(self, n_ticks: int, n_joints: int) -> None:
        self.n = 0
        self.t_s = np.zeros(n_ticks)
        self.pelvis_z_m = np.full(n_ticks, np.nan)
        self.tilt_rad = np.zeros(n_ticks)
        self.q_rad = np.zeros((n_ticks, n_joints))
        self.q_cmd_rad = np.zeros((n_ticks, n_joints))

    def add(self, t_s: float, state: RobotState, tilt: float, q_cmd: np.ndarray) -> None:
        i = self.n
        self.t_s[i] = t_s
        self.pelvis_z_m[i] = state.root.pos_m[2] if state.root is not None else np.nan
        self.tilt_rad[i] = tilt
        self.q_rad[i] = state.q_rad
        self.q_cmd_rad[i] = q_cmd
        self.n += 1

    def save(self, path: Path) -> None:
        n = self.n
        np.savez(path, t_s=self.t_s[:n], pelvis_z_m=self.pelvis_z_m[:n],
                 tilt_rad=self.tilt_rad[:n], q_rad=self.q_rad[:n], q_cmd_rad=self.q_cmd_rad[:n])


def run_stand(backend: RobotBackend, config: StandConfig | None = None,
              out_dir: str | Path | None = None) -> StandSummary:
    """Stand on ``backend`` (connected, or connected here) and return the summary; with
    ``out_dir``, also write ``summary.json`` and ``stand_ticks.npz`` there (on every exit).

    Every state goes through the runtime's safety supervisor checks
    (:meth:`~rbfm_sdk.runtime.safety.Supervisor.check_state`): a fall, a non-finite state,
    fatal fault flags (motor error, bus-off, over-temperature), joint velocity over the limit
    or no fresh state for ``safety.stale_state_s`` end the stand in damping at once
    (``stop_reason`` ``fault: KIND: ...``); a missing or stale state younger than that
    repeats the previous command, as in the runtime. The supervisor also starts the ramp, and
    refuses to (``stop_reason`` ``refused: ...``, nothing stiff is sent) on a backend without
    an IMU source or while a motor is above ``safety.motor_temp_exit_c``."""
    from rbfm_sdk.runtime.safety import FaultKind, Mode, Supervisor

    config = config if config is not None else StandConfig()
    robot = backend.robot
    dt = robot.control_dt_s
    n_ticks = max(1, int(round(config.duration_s / dt)))
    log = _Log(n_ticks, robot.n_joints)
    ramp = JointRamp(robot, dt, config.max_vel_rad_s, config.max_acc_rad_s2,
                     config.max_jerk_rad_s3)
    faults: list[dict[str, object]] = []
    refused: list[object] = []

    def emit(kind: str, tick: int, **f: object) -> None:
        if kind == "fault":
            faults.append({"tick": tick, **f})
        elif kind == "engage_refused":
            refused.append(f["detail"])

    sup = Supervisor(robot, emit=emit, ramp_factory=lambda _r: ramp)
    gains = (robot.kp, robot.kd)
    zeros = np.zeros(robot.n_joints)
    falls, fell_at, late, reason = 0, None, 0, "duration reached"
    ramp_s, damped, started = 0.0, False, False
    video = _Video(backend, config.video_fps, dt) if config.video_fps and out_dir else None
    wall0 = time.monotonic()
    state: RobotState | None = None
    last_cmd: JointCommand | None = None
    try:
        backend.connect()
        t_next = time.monotonic()
        for k in range(n_ticks):
            if k > 0:
                late += _wait(backend, dt, t_next + k * dt)
            sup.begin_tick(k)
            read = _read(backend)
            state = read if read is not None else state
            fresh = sup.check_state(read, backend.clock_s())
            if sup.mode is Mode.DAMPING:
                f = faults[-1]
                reason = f"fault: {f['fault']}: {f['detail']}"
                if f["fault"] == FaultKind.FALL.value:
                    falls, fell_at, reason = 1, k * dt, "fell"
                break
            if not fresh or read is None:
                if last_cmd is not None:  # young missing/stale state: hold the last command
                    backend.write_command(last_cmd)
                continue
            if not started:  # the supervisor starts the ramp (or refuses: hot, no IMU)
                sup.engage(read)
                if sup.mode is Mode.PASSIVE:
                    reason = f"refused: {refused[-1] if refused else 'not engaged'}"
                    break
                ramp_s, started = ramp.duration_s, True
            tilt = float(math3d.tilt(read.imu_quat_wxyz))
            q_cmd, dq_cmd, _ = ramp.step()
            log.add(k * dt, read, tilt, q_cmd)
            if video is not None:
                video.maybe_grab(k)
            last_cmd = JointCommand(q_rad=q_cmd, dq_rad_s=dq_cmd, kp_nm_per_rad=gains[0],
                                    kd_nm_s_per_rad=gains[1], tau_ff_nm=zeros)
            backend.write_command(last_cmd)
    except KeyboardInterrupt:
        reason = "interrupted"
        raise
    except BaseException as exc:
        reason = f"error: {exc!r}"
        raise
    finally:
        damped = _damp(backend, state)
        summary = _summarise(backend, config, log, ramp_s, falls, fell_at, late, damped,
                             reason, time.monotonic() - wall0)
        if out_dir is not None:
            out = Path(out_dir)
            out.mkdir(parents=True, exist_ok=True)
            log.save(out / "stand_ticks.npz")
            if video is not None:
                video.save(out / "stand.gif")
            (out / "summary.json").write_text(summary.to_json() + "\n")
    return summary


def _read(backend: RobotBackend) -> RobotState | None:
    """This tick's state, or ``None`` when the read failed (the supervisor judges how long
    that may last)."""
    try:
        return backend.read_state()
    except HalError:  # HalTimeoutError included
        return None


class _Video:
    """Offscreen frames every ``1 / fps`` s, written as an animated GIF (Pillow)."""

    def __init__(self, backend: RobotBackend, fps: float, dt_s: float) -> None:
        render = getattr(backend, "render_frame", None)
        if not callable(render):
            raise ValueError(f"video: backend {backend.name!r} cannot render frames")
        self.render, self.fps = render, fps
        self.every = max(1, int(round(1.0 / (fps * dt_s))))
        self.frames: list[np.ndarray] = []

    def maybe_grab(self, tick: int) -> None:
        if tick % self.every == 0:
            self.frames.append(self.render())

    def save(self, path: Path) -> None:
        if not self.frames:
            return
        from PIL import Image  # lazy: only for --video

        images = [Image.fromarray(f) for f in self.frames]
        images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                       duration=int(round(1000 / self.fps)))


def _wait(backend: RobotBackend, dt: float, deadline: float) -> int:
    """Move to the next tick: lockstep advances the simulation; otherwise sleep to the
    absolute deadline. Returns 1 if the tick starts more than one period late."""
    if backend.lockstep:
        backend.advance(dt)
        return 0
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)
    return int(time.monotonic() - deadline > dt)


def _damp(backend: RobotBackend, state: RobotState | None) -> bool:
    if not backend.connected:
        return False
    q = state.q_rad if state is not None and state.finite else None
    backend.write_command(JointCommand.damping(backend.robot, q))
    return True


def _summarise(backend: RobotBackend, config: StandConfig, log: _Log, ramp_s: float, falls: int,
               fell_at: float | None, late: int, damped: bool, reason: str,
               wall_s: float) -> StandSummary:
    robot = backend.robot
    n = log.n
    z = log.pelvis_z_m[:n]
    has_z = n > 0 and bool(np.isfinite(z).any())
    err = np.abs(log.q_rad[n - 1] - robot.default_q) if n else np.zeros(robot.n_joints)
    stats = getattr(backend, "realtime_stats", None)
    rtf = stats().factor if callable(stats) and not backend.lockstep else None
    return StandSummary(
        backend=backend.name, lockstep=backend.lockstep, duration_s=n * robot.control_dt_s,
        wall_s=wall_s, ticks=n, ramp_s=ramp_s,
        min_pelvis_height_m=float(np.nanmin(z)) if has_z else None,
        final_pelvis_height_m=float(z[-1]) if has_z else None,
        max_tilt_rad=float(log.tilt_rad[:n].max()) if n else 0.0,
        falls=falls, fell_at_s=fell_at,
        final_max_joint_error_rad=float(err.max()),
        final_worst_joint=robot.joint_names[int(err.argmax())],
        late_ticks=late, realtime_factor=rtf, ended_in_damping=damped, stop_reason=reason,
    )
