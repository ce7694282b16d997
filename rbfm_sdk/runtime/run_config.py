"""What one run is: :class:`RunConfig` (validated when made; every error a
:class:`~rbfm_sdk.errors.ConfigError` naming the field) and the pushes it applies."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.chunks import EnsembleConfig
from rbfm_sdk.runtime.clock import DEFAULT_RT_PRIORITY
from rbfm_sdk.runtime.reach_refine import ReachRefineConfig
from rbfm_sdk.runtime.replan import ReplanConfig
from rbfm_sdk.runtime.safety import SupervisorConfig

if TYPE_CHECKING:
    from rbfm_sdk.runtime.reaching import ReachingConfig

@dataclass(frozen=True, kw_only=True)
class Push:
    """A push at run time ``t_s``: ``force_n`` (world, N) on ``body`` for ``duration_s``."""

    t_s: float
    body: str = "torso_link"
    force_n: tuple[float, float, float] = (100.0, 0.0, 0.0)
    duration_s: float = 0.1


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
        if self.rt_priority is not None and not (
                isinstance(self.rt_priority, int) and 1 <= self.rt_priority <= 99):
            raise ConfigError(f"RunConfig.rt_priority = {self.rt_priority!r}: must be a "
                              f"SCHED_FIFO priority in [1, 99], or None (normal scheduling)")
        if not isinstance(self.pin_cpus, bool):
            raise ConfigError(f"RunConfig.pin_cpus = {self.pin_cpus!r}: must be True or False")
        if not isinstance(self.idle_spinner, bool):
            raise ConfigError(f"RunConfig.idle_spinner = {self.idle_spinner!r}: must be True "
                              f"or False")
        if not self.duration_s > 0:
            raise ConfigError(f"RunConfig.duration_s = {self.duration_s}: must be > 0")
        if self.worker not in ("process", "thread"):
            raise ConfigError(f"RunConfig.worker = {self.worker!r}: valid: process, thread")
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
