"""What one run is: :class:`RunConfig` (validated when made; every error a
:class:`~rbfm_sdk.errors.ConfigError` naming the field) and the pushes it applies."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from rbfm_sdk import config_checks as check
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.chunks import EnsembleConfig
from rbfm_sdk.runtime.clock import DEFAULT_RT_PRIORITY
from rbfm_sdk.runtime.commands import CMD_VEL_MAX, MAX_TEXT_LEN, TARGET_MAX_M
from rbfm_sdk.runtime.reach_refine import ReachRefineConfig
from rbfm_sdk.runtime.replan import ReplanConfig
from rbfm_sdk.runtime.safety import SupervisorConfig

if TYPE_CHECKING:
    from rbfm_sdk.runtime.reaching import ReachingConfig

MAX_DURATION_S = check.MAX_DURATION_S
#: a push's force bound per axis (N): six times the G1's weight (33 kg) and, held for
#: :data:`PUSH_MAX_DURATION_S`, an impulse MuJoCo still integrates (2000 N on all three axes
#: for 1 s: no instability warning, the state finite; 1e5 N for 0.1 s: unstable)
PUSH_MAX_FORCE_N = 2000.0
PUSH_MAX_DURATION_S = 1.0
PORT_MAX = 65535
MAX_TORCH_THREADS = 256


@dataclass(frozen=True, kw_only=True)
class Push:
    """A push at run time ``t_s``: ``force_n`` (world, N) on ``body`` for ``duration_s``.
    The force is bounded per axis by :data:`PUSH_MAX_FORCE_N` and the duration by
    :data:`PUSH_MAX_DURATION_S`; whether ``body`` exists is the robot model's to say
    (:func:`rbfm_sdk.commands._refusals.check_push_bodies` at the command line)."""

    t_s: float
    body: str = "torso_link"
    force_n: tuple[float, float, float] = (100.0, 0.0, 0.0)
    duration_s: float = 0.1

    def __post_init__(self) -> None:
        check.real("Push", "t_s", self.t_s, lo=0.0)
        if not (isinstance(self.body, str) and self.body):
            raise check.FieldError("Push", "body", self.body, "must be a body's name")
        force = tuple(self.force_n) if isinstance(self.force_n, (tuple, list)) else ()
        rule = (f"must be 3 finite numbers in [-{PUSH_MAX_FORCE_N:g}, {PUSH_MAX_FORCE_N:g}] N "
                f"(world x, y, z)")
        if len(force) != 3:
            raise check.FieldError("Push", "force_n", self.force_n, rule)
        for f in force:
            try:
                check.real("Push", "force_n", f, lo=-PUSH_MAX_FORCE_N, hi=PUSH_MAX_FORCE_N)
            except check.FieldError:
                raise check.FieldError("Push", "force_n", self.force_n, rule) from None
        object.__setattr__(self, "force_n", tuple(float(f) for f in force))
        check.real("Push", "duration_s", self.duration_s, lo=0.0, hi=PUSH_MAX_DURATION_S,
                   lo_open=True)


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything one run needs. ``port=None``: no live command channel; 0: any free port.
    ``out_dir=None``: keep telemetry in memory only. ``reaching``: a scripted (moving)
    target and localisation (:mod:`rbfm_sdk.runtime.reaching`); its target replaces
    ``target_w`` and live target commands."""

    hal: str = "mujoco"
    hal_options: dict[str, Any] = field(default_factory=dict)
    robot: str = "g1_29dof"
    lockstep: bool = True
    duration_s: float = 10.0
    text: str | None = None
    script: str | None = None
    target_w: tuple[float, float, float] | None = None
    reaching: ReachingConfig | None = None
    worker: str = "process"
    torch_threads: int = 1  # the planner's
    loop_torch_threads: int = 1  # the tracker's, in the loop's process (0: leave as is)
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    pushes: tuple[Push, ...] = ()
    port: int | None = None
    out_dir: str | None = None
    video: str | None = None
    # real time: SCHED_FIFO priority (1-99) of the loop's thread where the OS permits it
    # (else normal scheduling, said in the summary's meta); None: normal scheduling
    rt_priority: int | None = DEFAULT_RT_PRIORITY
    reference: str | None = None  # track this motion (.npz 'frames') open loop: no planner
    # what the user states of the reference file (else its sidecar, the file, the format's
    # convention: rbfm_sdk.motion_files.read_motion)
    reference_fps: float | None = None
    reference_quat_order: str | None = None
    policy: str | None = None  # an RL velocity policy (spec name or YAML) instead of the pair
    cmd_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # its command [vx, vy, wz]
    profile: bool = False  # time every tick's stages (summary "profile", profile.npz)
    pin_cpus: bool = True  # real time, emulator process, >= 2 CPUs: pin the loop apart
    # with the loop pinned to a CPU of its own: keep that CPU from halting between ticks
    # with a spinner process at SCHED_IDLE (it yields to every other task; see _spinner)
    idle_spinner: bool = True
    # close a reach in range by arm IK from the measured body (rbfm_sdk.runtime.reach_refine);
    # None: off
    reach_refine: ReachRefineConfig | None = field(default_factory=ReachRefineConfig)

    def __post_init__(self) -> None:
        self._check_fields()
        if self.reaching is not None:
            if self.reaching.target is not None and self.target_w:
                raise ConfigError("RunConfig: give the target either as target_w or as "
                                  "reaching.target, not both")
            if self.lockstep and self.reaching.resolved()[0] == "tcp":
                raise ConfigError("--localization tcp:HOST:PORT is a wall-clock stream: use "
                                  "it with --realtime (lockstep runs: --localization emulated)")
        if self.reference and (self.text or self.script or self.target_w or self.reaching):
            raise ConfigError("--reference tracks a given motion with no planner: it takes "
                              "no --text, --script or --target")
        if self.policy and (self.text or self.target_w or self.reaching or self.reference):
            raise ConfigError("--policy drives a velocity policy: it takes --cmd-vel (and "
                              "--script 'T:cmd_vel=VX,VY,WZ'), not --text, --target or "
                              "--reference")
        if self.script and self.policy is None and "cmd_vel=" in self.script:
            raise ConfigError("--script cmd_vel=… entries command a velocity policy: add "
                              "--policy NAME")
        if any(v != 0.0 for v in self.cmd_vel) and self.policy is None:
            raise ConfigError("--cmd-vel commands a velocity policy: add --policy NAME "
                              "(e.g. holosoma-loco)")
        if self.video and not self.lockstep:
            raise ConfigError("--video renders ~60 ms a frame on this CPU: use it with "
                              "--lockstep (a real-time run would miss its deadlines)")

    def _check_fields(self) -> None:
        """Each field's own range (:class:`~rbfm_sdk.config_checks.FieldError` names it)."""
        name = "RunConfig"
        if self.rt_priority is not None and not (
                isinstance(self.rt_priority, int) and 1 <= self.rt_priority <= 99):
            raise check.FieldError(name, "rt_priority", self.rt_priority, "must be a SCHED_FIFO "
                                   "priority in [1, 99], or None (normal scheduling)")
        for flag in ("lockstep", "profile", "pin_cpus", "idle_spinner"):
            check.flag(name, flag, getattr(self, flag))
        for text in ("hal", "robot"):
            if not (isinstance(getattr(self, text), str) and getattr(self, text)):
                raise check.FieldError(name, text, getattr(self, text), "must be a name")
        for opt in ("text", "script"):
            if getattr(self, opt) is not None and not isinstance(getattr(self, opt), str):
                raise check.FieldError(name, opt, getattr(self, opt), "must be a str or None")
        for opt in ("out_dir", "video", "reference", "policy"):
            if getattr(self, opt) is not None and not isinstance(getattr(self, opt),
                                                                 (str, os.PathLike)):
                raise check.FieldError(name, opt, getattr(self, opt), "must be a path or None")
        if self.text is not None and len(self.text) > MAX_TEXT_LEN:
            raise check.FieldError(name, "text", self.text[:40] + "...",
                                   f"at most {MAX_TEXT_LEN} characters")
        check_duration_s(self.duration_s)
        if self.reference_fps is not None:
            check.real(name, "reference_fps", self.reference_fps, lo=0.0, hi=1000.0,
                       lo_open=True)
        if self.reference_quat_order is not None:
            check.choice(name, "reference_quat_order", self.reference_quat_order,
                         ("wxyz", "xyzw"))
        if (self.reference_fps or self.reference_quat_order) and not self.reference:
            raise check.FieldError(name, "reference_fps" if self.reference_fps
                                   else "reference_quat_order",
                                   self.reference_fps or self.reference_quat_order,
                                   "states what a reference file holds: give reference too")
        check.choice(name, "worker", self.worker, ("process", "thread"))
        check.integer(name, "torch_threads", self.torch_threads, lo=1, hi=MAX_TORCH_THREADS)
        check.integer(name, "loop_torch_threads", self.loop_torch_threads, lo=0,
                      hi=MAX_TORCH_THREADS)
        if self.port is not None:
            check.integer(name, "port", self.port, lo=0, hi=PORT_MAX)
        if self.target_w is not None:
            _three(name, "target_w", self.target_w, TARGET_MAX_M, "m, world")
        _three(name, "cmd_vel", self.cmd_vel, CMD_VEL_MAX, "m/s, m/s, rad/s")
        for field_name, cls in (("ensemble", EnsembleConfig), ("replan", ReplanConfig),
                                ("supervisor", SupervisorConfig)):
            if not isinstance(getattr(self, field_name), cls):
                raise check.FieldError(name, field_name, getattr(self, field_name),
                                       f"must be a {cls.__name__}")
        if self.reach_refine is not None and not isinstance(self.reach_refine,
                                                            ReachRefineConfig):
            raise check.FieldError(name, "reach_refine", self.reach_refine,
                                   "must be a ReachRefineConfig or None (off)")
        for p in self.pushes:
            if not isinstance(p, Push):
                raise check.FieldError(name, "pushes", p, "must hold Push values")
            if p.t_s >= self.duration_s:
                raise check.FieldError(name, "pushes", p, f"t_s must be within the run, "
                                       f"[0, {self.duration_s:g}) s")


def check_duration_s(value: Any) -> float:
    """``RunConfig.duration_s``: a finite number in (0, :data:`MAX_DURATION_S`]."""
    return check.real("RunConfig", "duration_s", value, lo=0.0, hi=MAX_DURATION_S,
                      lo_open=True)


def _three(owner: str, field_name: str, value: Any, bound: float, units: str) -> None:
    """``value``: 3 finite numbers within ``±bound``."""
    rule = f"must be 3 finite numbers in [-{bound:g}, {bound:g}] ({units})"
    values = tuple(value) if isinstance(value, (tuple, list)) else ()
    if len(values) != 3:
        raise check.FieldError(owner, field_name, value, rule)
    for v in values:
        try:
            check.real(owner, field_name, v, lo=-bound, hi=bound)
        except check.FieldError:
            raise check.FieldError(owner, field_name, value, rule) from None
