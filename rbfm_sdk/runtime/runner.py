"""Assemble and run the closed loop from one :class:`RunConfig`.

>>> with Runtime(RunConfig(hal="mujoco", duration_s=10, text="walk forward")) as rt:
...     summary = rt.run()

The runtime owns the HAL backend, the planner worker, the command channel and the run
directory; leaving the ``with`` block closes them all (the HAL sends damping) and writes
the run directory, also on exceptions, Ctrl-C or SIGTERM (see :meth:`Runtime.run`).

Real time on ``--hal mujoco`` runs the emulator in its own process
(:mod:`rbfm_sdk.hal.mujoco_process`; ``hal_options={"process": False}`` keeps it a thread of
this one); then, with two or more CPUs, the loop's thread is pinned to one CPU and the emulator
and planner processes to the others (``RunConfig.pin_cpus``), and the loop's process freezes
its warm-up objects out of the garbage collector (:func:`gc.freeze`). The summary's
``emulator`` says where physics ran and ``placement`` what was pinned where.

Every run's summary has ``startup_s``: the seconds of each start-up stage of the loop's
process up to the first tick (``planner_startup_s``: those of the planner worker, in
parallel); with ``RunConfig(profile=True)`` also ``profile``, the per-stage breakdown of the
ticks (:mod:`rbfm_sdk.runtime.profile`), and the run directory ``profile.npz``.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import signal
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk.config import RobotConfig, load_robot_config
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal import create_backend
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import Tracker
from rbfm_sdk.runtime.chunks import ChunkBuffer
from rbfm_sdk.runtime.clock import Clock, StepClock, WallClock
from rbfm_sdk.runtime.command_model import parse_script
from rbfm_sdk.runtime.command_server import CommandServer
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.command_text import TextService
from rbfm_sdk.runtime.loop import ControlLoop
from rbfm_sdk.runtime.models_source import (  # noqa: F401  (re-exported)
    DEMO_BUNDLE,
    ENGINES,
    BundleModels,
    ModelSource,
    pick_engine,
    resolve_bundle,
)
from rbfm_sdk.runtime.placement import (
    children_of,
    set_affinity,
    set_fifo,
    spawn_spinner,
    threads_of,
)
from rbfm_sdk.runtime.planner_worker import PlannerWorker, make_worker
from rbfm_sdk.runtime.profile import StartupTimer, TickProfiler
from rbfm_sdk.runtime.reach_refine import ReachRefiner
from rbfm_sdk.runtime.recording import bundle_hashes
from rbfm_sdk.runtime.reference import ReferencePlayer, VelocityReference, load_reference
from rbfm_sdk.runtime.replan import PlanSource, Replanner
from rbfm_sdk.runtime.run_config import Push, RunConfig  # noqa: F401  (re-exported)
from rbfm_sdk.runtime.safety import Supervisor, Watchdog
from rbfm_sdk.runtime.telemetry import RunRecorder

if TYPE_CHECKING:
    from rbfm_sdk.runtime.reaching import ReachSession


class Runtime:
    """Builds the parts of a run from a :class:`RunConfig` (``models`` defaults to the
    demo bundle; ``backend`` to ``create_backend(config.hal, ...)``; ``worker`` to
    ``make_worker(config.worker, models)``, the planner's). ``startup``: the
    timer of the start-up stages, started now unless given (the CLI passes one that counts
    from process start)."""

    def __init__(self, config: RunConfig, models: ModelSource | None = None, *,
                 backend: RobotBackend | None = None, robot: RobotConfig | None = None,
                 startup: StartupTimer | None = None,
                 worker: PlannerWorker | None = None) -> None:
        self.startup = startup if startup is not None else StartupTimer()
        self.config = config
        self.robot = robot if robot is not None else load_robot_config(config.robot)
        self.models = models if models is not None else resolve_bundle(None)
        self._backend_given = backend
        self._worker_given = worker  # a batched engine's planner handle (rbfm_sdk.bench)
        self.backend: RobotBackend | None = None
        self.worker: PlannerWorker | None = None
        self.server: CommandServer | None = None
        self.texts: TextService | None = None  # the command side's text encoder
        self.loop: ControlLoop | None = None
        self.watchdog: Watchdog | None = None
        self.reach: ReachSession | None = None
        capacity = int(config.duration_s / self.robot.control_dt_s) + 500
        self.recorder = RunRecorder(config.out_dir, dt_s=self.robot.control_dt_s,
                                    capacity=capacity)
        self.profiler = TickProfiler(capacity) if config.profile else None
        self.summary: dict[str, Any] | None = None
        self.placement: dict[str, Any] = {"pinned": False, "reason": "not started"}
        # the loop process's other threads' scheduling before the run (_raise_others)
        self._helper_sched: dict[int, tuple[int, os.sched_param]] = {}
        self._video: Any = None

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> Runtime:
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self) -> None:
        c, r, mark = self.config, self.robot, self.startup.mark
        mark("runtime_init")  # robot config, recorder (and before it, the caller's set-up)
        reference = (load_reference(c.reference, fps=c.reference_fps,
                                    quat_order=c.reference_quat_order)
                     if c.reference else None)
        policy = None
        if c.policy is not None:
            from rbfm_sdk.policies import PolicyTracker

            policy = PolicyTracker.load(c.policy, r)  # checked (hash, shapes, joints) first
            mark("policy_load")
        elif reference is None:
            self.texts = TextService.for_models(
                self.models, eager=c.port is not None and not c.lockstep)
            self.worker = self._worker_given or make_worker(c.worker, self._planner_models(),
                                                            torch_threads=c.torch_threads)
            self.worker.start()  # the planner loads in parallel with everything below
            mark("planner_start")
        else:
            mark("reference_load")
        tracker: Tracker = policy if policy is not None else self.models.load_tracker()
        source = c.policy or getattr(self.models, "path", None) or type(tracker).__name__
        r.check_gains(tracker.kp_nm_per_rad, tracker.kd_nm_s_per_rad,
                      f"tracker gains ({source})")  # before connect: nothing reached a motor
        if c.loop_torch_threads > 0 and "torch" in sys.modules:
            import torch  # the tracker's intra-op threads: more only steal the loop's core

            torch.set_num_threads(c.loop_torch_threads)
        if policy is None:
            mark("tracker_load")  # bundle check (manifest, sha256 of every file), engine
        self.backend = self._backend_given or self._make_backend()
        prepare = getattr(self.backend, "prepare", None)
        if callable(prepare):  # the emulator process starts while the planner loads
            prepare()
        mark("hal_create")
        commands = CommandState(text=c.text, target_w=c.target_w, cmd_vel=c.cmd_vel,
                                schedule=parse_script(c.script) if c.script else None,
                                encode=None if self.texts is None else self.texts.encode_given)
        if self.texts is not None:
            mark("text_encode")  # the initial and scripted texts (the table answers most)
        if c.port is not None:
            self.server = CommandServer(commands, c.port, texts=self.texts,
                                        dt_s=r.control_dt_s)
            self.server.start()
            mark("command_server")
        clock = self._make_clock()
        if c.supervisor.require_imu and not self.backend.has_imu:
            raise ConfigError(
                f"--hal {self.backend.name}: this backend has no IMU source (real CAN motors "
                "carry none), so the supervisor could not see a fall (no tilt, no pelvis "
                "height): refusing to run active. Give the robot an IMU source, run the "
                "emulated bank (can: emulator='mujoco'), or, for a robot bolted to a stand "
                "only, SupervisorConfig(require_imu=False)")
        sup = Supervisor(r, c.supervisor, emit=self.recorder.emit)
        replanner: PlanSource
        if policy is not None:
            replanner = VelocityReference(commands, policy.default_q, r.initial_root_pos_m[2],
                                          n_buf=c.replan.n_buf,
                                          lookahead=max(policy.goal_offsets))
        elif reference is not None:
            replanner = ReferencePlayer(reference, n_buf=c.replan.n_buf)
        else:
            assert self.worker is not None
            replanner = Replanner(self.worker, c.replan, dt_s=r.control_dt_s,
                                  lockstep=isinstance(clock, StepClock),
                                  target_lead_s=getattr(self.models, "target_lead_s", 0.0),
                                  embedding=commands.embedding_for
                                  if self.texts is not None else None)
        reach = self._make_reach()
        self.loop = ControlLoop(
            r, self.backend, clock, tracker, replanner, sup, ChunkBuffer(c.ensemble),
            self.recorder, commands, root_source=None if reach is None else reach.root_source,
            target_source=reach.target_source if reach and reach.provides_target else None,
            plan_gate=None if reach is None else reach.plan_gate, profiler=self.profiler,
            refiner=self._make_refiner(reach, commands, tracker)
            if isinstance(replanner, Replanner) else None)
        sc = c.supervisor
        if sc.watchdog_ticks > 0 and (not c.lockstep or sc.watchdog_in_lockstep):
            self.watchdog = Watchdog(self.backend, sc.watchdog_ticks * r.control_dt_s,
                                     busy_bound_s=max(sc.watchdog_busy_s,
                                                      sc.watchdog_ticks * r.control_dt_s),
                                     emit=self.recorder.emit)
            self.loop.watchdog = self.watchdog
        for p in c.pushes:
            self.loop.at(p.t_s, self._push_action(p))
        hooks = [] if reach is None else [reach.on_tick]
        if c.video:
            from rbfm_sdk.runtime.video import VideoRecorder

            self._video = VideoRecorder(self.backend, c.video, fps=25,
                                        markers=None if reach is None else reach.markers,
                                        caption=_caption(self.loop))
            hooks.insert(0, self._video.on_tick)
        self.loop.on_tick = _chain(hooks)
        self.recorder.meta.update(self._meta())
        mark("loop_build")  # supervisor, replanner, chunk buffer, reaching, video, the loop
        if self.worker is not None:
            t0 = time.monotonic()
            self.worker.wait_ready(c.replan.startup_timeout_s)
            self.recorder.meta["planner_load_s"] = round(time.monotonic() - t0, 3)
            mark("planner_wait")  # what was left of the planner's load in its worker
        self._warm_up_texts()
        if not c.lockstep:  # before the robot starts living: in damping it sags meanwhile
            self._warm_up_standing(tracker)  # the first call (~0.25 s of TorchScript here)
            mark("tracker_prewarm")
            gc.collect()  # the garbage of the set-up (~0.1 s with torch loaded)
        # connect last: a real-time backend starts living (physics, bus) on connect
        self.backend.connect()
        if reach is not None:
            reach.open()  # the stream starts with the backend's clock
        mark("hal_connect")
        self._warm_up_tracker(tracker)
        mark("tracker_warmup")
        bundle = getattr(self.models, "path", None) if c.policy is None else None
        self.recorder.start_recording({"config": dataclasses.asdict(c),
                                       "bundle": bundle_hashes(bundle),
                                       # with the config, what `rbfm-sdk replay` reloads
                                       "models": dataclasses.asdict(self.models)
                                       if isinstance(self.models, BundleModels) else None},
                                      bundle=bundle)

    def _planner_models(self) -> ModelSource:
        """The planner worker's model source: with a text service on the command side the
        worker loads no encoder model of its own (requests carry their embeddings)."""
        if self.texts is not None and isinstance(self.models, BundleModels):
            return dataclasses.replace(self.models, preload_text=False)
        return self.models

    def _warm_up_texts(self) -> None:
        """Real time with a live channel: load the text encoder's model before the robot
        engages, so that a live text is answered in well under a second (encoding only);
        bounded by ``ReplanConfig.startup_timeout_s``. A model that fails to load is said in
        the meta; texts in the table still work and the others are refused with why."""
        t = self.texts
        if t is None or self.config.port is None or self.config.lockstep:
            return
        ready = t.warm(self.config.replan.startup_timeout_s)
        self.recorder.meta["text_encoder"] = {
            "ready": ready, "warm_s": None if t.warm_s is None else round(t.warm_s, 3),
            "error": t.error}
        self.startup.mark("text_encoder_warm")

    def _warm_up_standing(self, tracker: Tracker) -> None:
        """Real time: first tracker calls on a made-up standing state, before connect. The
        emulator process lives from connect as a robot does, and the first TorchScript call
        took 0.24 s here: damped meanwhile, the robot sagged 0.15 rad before the first tick
        (the in-process physics thread had stood still for want of the GIL). Best effort:
        the warm-up on the real state below reports a tracker that fails."""
        r = self.robot
        n, quat = r.n_joints, np.asarray(r.initial_root_quat_wxyz, dtype=np.float64)
        root = RootPose(pos_m=np.asarray(r.initial_root_pos_m, dtype=np.float64), quat_wxyz=quat,
                        lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3), ground_truth=True)
        state = RobotState(timestamp_s=0.0, q_rad=r.default_q.copy(), dq_rad_s=np.zeros(n),
                           tau_est_nm=np.zeros(n), imu_quat_wxyz=quat, gyro_rad_s=np.zeros(3),
                           accel_m_s2=np.array([0.0, 0.0, 9.81]), motor_temp_c=np.full(n, 35.0),
                           root=root)
        frame = np.concatenate([root.pos_m, quat, r.default_q])
        goals = np.tile(frame, (len(tracker.goal_offsets), 1))
        try:
            tracker.reset(state, root)
            for _ in range(3):
                tracker.act(state, root, goals)
        except Exception:
            pass

    def _warm_up_tracker(self, tracker: Tracker) -> None:
        """A few tracker calls on the first real state, so that first-call compilation
        does not land on a tick; the tracker is reset again when ACTIVE starts."""
        assert self.backend is not None and self.loop is not None
        state = self.backend.read_state()
        root = self.loop._root(state)
        self.loop._measure(state)
        goals = np.tile(self.loop._frame, (len(tracker.goal_offsets), 1))
        tracker.reset(state, root)
        for _ in range(3):
            tracker.act(state, root, goals)

    def _make_refiner(self, reach: ReachSession | None, commands: CommandState,
                      tracker: Tracker) -> ReachRefiner | None:
        """The reach refiner of a planned run (:mod:`rbfm_sdk.runtime.reach_refine`): the
        target seen now from the reaching session, else the command's target; none for a
        tracker without ``free_arm_share``."""
        cfg = self.config.reach_refine
        share = getattr(tracker, "free_arm_share", None)
        if cfg is None or not callable(share):
            return None
        if reach is not None and reach.provides_target:
            target_now = reach.target_now
        else:
            def target_now(state: RobotState) -> np.ndarray | None:
                return commands.target_w
        return ReachRefiner(self.robot, cfg, target_now, share, self.robot.control_dt_s)

    def _make_reach(self) -> ReachSession | None:
        if self.config.reaching is None:
            return None
        from rbfm_sdk.runtime.reaching import ReachSession

        assert self.backend is not None
        self.reach = ReachSession(self.config.reaching, self.robot, self.backend,
                                  lockstep=self.config.lockstep, emit=self.recorder.emit)
        return self.reach

    def _make_backend(self) -> RobotBackend:
        c = self.config
        opts = dict(c.hal_options)
        if c.hal == "mujoco":
            opts.setdefault("lockstep", c.lockstep)
        return create_backend(c.hal, self.robot, **opts)

    def _make_clock(self) -> Clock:
        assert self.backend is not None
        dt = self.robot.control_dt_s
        if self.config.lockstep:
            if not self.backend.lockstep:
                raise ConfigError(f"--lockstep needs a simulated backend; {self.backend.name} "
                                  f"runs in real time (use --realtime)")
            return StepClock(self.backend, dt)
        # real time: a backend that is still lockstep (e.g. mock) is paced by the wall clock
        return WallClock(dt, on_tick=self.backend.advance if self.backend.lockstep else None)

    def _push_action(self, p: Push):
        def act() -> None:
            push = getattr(self.backend, "push", None)
            if push is None:
                raise ConfigError(f"--push: backend {self.config.hal!r} cannot push")
            push(p.body, p.force_n, p.duration_s)
        return act

    def _meta(self) -> dict[str, Any]:
        c = self.config
        return {"hal": c.hal, "lockstep": c.lockstep, "worker": c.worker,
                "ensemble": c.ensemble.mode.value, "act_m": c.ensemble.act_m,
                "n_buf": c.replan.n_buf, "lockstep_latency_ticks": c.replan.lockstep_latency_ticks,
                "text": c.text, "script": c.script, "duration_s": c.duration_s,
                "models": type(self.models).__name__ if c.policy is None else None,
                "policy": c.policy, "cmd_vel": list(c.cmd_vel),
                "port": None if self.server is None else self.server.port,
                "reaching": None if c.reaching is None else {
                    **dataclasses.asdict(c.reaching),
                    "localization": self.reach.kind if self.reach else None},
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    # ------------------------------------------------------------------ running

    def run(self) -> dict[str, Any]:
        """Run until the loop ends; a first KeyboardInterrupt asks for a controlled stop
        (STOPPING → DAMPING), a second one ends at once. An exception that escapes a tick
        damps the backend first (latched), and only then is anything cleaned up or written.
        Returns the run summary."""
        loop = self.loop
        assert loop is not None, "use Runtime as a context manager"
        realtime = not self.config.lockstep
        sched = None  # the calling thread's scheduling before the run, given back after it
        if self.config.rt_priority is not None and realtime:
            sched = os.sched_getscheduler(0), os.sched_getparam(0)
            self.recorder.meta["rt_priority"] = set_fifo(self.config.rt_priority)
        restore = self._place_cpus() if realtime else None
        prio = self.config.rt_priority
        if (sched is not None and prio is not None
                and self.recorder.meta["rt_priority"].startswith("SCHED_FIFO")):
            self.recorder.meta["rt_priority_others"] = self._raise_others(prio)
        if realtime:  # set-up and warm-up objects out of the collector's way (collected in
            gc.freeze()  # _open): full collections on a tick traverse only the run's own
        if self.watchdog is not None:
            self.watchdog.start()
        spinner = (spawn_spinner(self.placement["loop"])
                   if self.placement.get("pinned") and self.config.idle_spinner else None)
        if spinner is not None:
            self.placement["idle_spinner"] = spinner
        loop.clock.start()
        self.startup.mark("first_tick")  # from the end of the set-up to the loop's start
        interrupted = False
        try:
            while not loop.done:
                try:
                    loop.step(self.config.duration_s)
                except KeyboardInterrupt:
                    if interrupted:
                        raise
                    interrupted = True
                    loop.stop("interrupted")
        except BaseException as exc:  # damp first: telemetry, plots and joins come after
            loop.damp_now(f"{type(exc).__name__} escaped tick {loop.tick}: {exc}")
            raise
        finally:
            if self.watchdog is not None:
                self.watchdog.stop()
            if realtime:
                gc.unfreeze()
            if spinner is not None:
                os.kill(spinner, signal.SIGKILL)
                os.waitpid(spinner, 0)
            for tid, cpus in (restore or {}).items():
                set_affinity(tid, cpus)  # a thread that ended meanwhile: refused, ignored
            if sched is not None:  # not FIFO for the write-out, nor for a next run
                os.sched_setscheduler(0, *sched)
            for tid, old in self._helper_sched.items():
                try:
                    os.sched_setscheduler(tid, *old)
                except OSError:  # ended meanwhile
                    pass
            self._helper_sched.clear()
            if self.worker is not None:  # its exit overlaps the write-out; close() joins it
                self.worker.stop()
            self.summary = self._finish()
        return self.summary

    def _place_cpus(self) -> dict[int, set[int]] | None:
        """Pin the loop's thread to one CPU and the emulator process (and the planner
        process with it) to the others, so that physics (500 steps/s) never takes the loop's
        core; only where the emulator is a process and this process may use >= 2 CPUs.

        The other threads of this process (command server, recorder, console) go with
        the emulator and the planner, and under SCHED_FIFO above the planner
        (:meth:`_raise_others`): they share the interpreter lock with the loop, and while
        they floated the loop's replan stage once took 28 ms, as long as the chunk its
        request had just started (a deadline miss in a 30 s walk; as we read it, one of
        them held the lock and the real-time planner preempted it). On the loop's CPU
        instead they cost its ticks ~10 % (their work between ticks evicts its caches:
        tick p50 3.30 / 3.04 against 2.96 / 2.58 ms, alternating). Returns each pinned
        thread's previous CPU set (``0``: the loop's), restored after the run; ``None`` if
        nothing was pinned."""
        emulator = getattr(self.backend, "pid", None) if self.backend is not None else None
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        why = ("RunConfig.pin_cpus = False" if not self.config.pin_cpus
               else "no emulator process to place apart" if not isinstance(emulator, int)
               else f"{len(cpus)} CPU available" if len(cpus) < 2 else None)
        if why is not None or not isinstance(emulator, int):
            self.placement = {"pinned": False, "reason": why}
            return None
        # the last CPU for the loop (CPU 0 takes most interrupts), the rest for the others
        loop_cpus, other = {cpus[-1]}, set(cpus[:-1])
        before = {0: os.sched_getaffinity(0)}
        placed: dict[str, Any] = {"pinned": True, "cpus": cpus}
        placed["loop"] = set_affinity(0, loop_cpus)
        me = threading.get_native_id()
        for tid in threads_of(os.getpid()):
            if tid != me:
                try:
                    before[tid] = os.sched_getaffinity(tid)
                except OSError:  # ended meanwhile
                    continue
                placed.setdefault("loop_process_threads", {})[tid] = set_affinity(
                    tid, other)
        placed["emulator"] = set_affinity(emulator, other, all_threads=True)
        pid = None if self.worker is None else self.worker.pid
        if isinstance(pid, int):
            placed["planner"] = set_affinity(pid, other, all_threads=True)
            for child in children_of(pid):  # its own text encoder's process, if any (nice 19)
                placed.setdefault("planner_children", {})[child] = set_affinity(
                    child, other, all_threads=True)
        text_pid = None if self.texts is None else self.texts.pid
        if text_pid is not None:  # the command side's encoder process
            placed["text_encoder"] = set_affinity(text_pid, other, all_threads=True)
        self.placement = placed
        return before

    def _raise_others(self, priority: int) -> dict[str, str]:
        """With the loop's thread at SCHED_FIFO ``priority``: the emulator's threads at
        ``priority - 5``, the loop process's other threads at ``priority - 8`` and the
        planner's at ``priority - 10``, so that on their shared CPU the 500 Hz physics steps
        preempt a chunk's computation, a thread holding the loop's interpreter lock is not
        preempted by the planner, and all of them preempt whatever else runs (a training run
        beside the robot's software), while the loop preempts them all. The command side's
        text encoder process goes at ``priority - 12``: below all of them, above the rest
        (at nice 19 beside a loaded machine one encode took seconds and live texts were
        refused). The planner's own encoder process, if any, stays at nice 19. Each says
        what it got (the loop process's threads get their old scheduling back after the
        run: :meth:`run`)."""
        got: dict[str, str] = {}
        emulator = getattr(self.backend, "pid", None) if self.backend is not None else None
        planner = None if self.worker is None else self.worker.pid
        helpers = self.placement.get("loop_process_threads", {})
        for tid in helpers:
            try:
                self._helper_sched[tid] = os.sched_getscheduler(tid), os.sched_getparam(tid)
            except OSError:  # ended meanwhile
                pass
        said = {set_fifo(max(1, priority - 8), tid) for tid in self._helper_sched}
        if said:
            got["loop_process_threads"] = " / ".join(sorted(said))
        for name, pid, prio in (("emulator", emulator, max(1, priority - 5)),
                                ("planner", planner, max(1, priority - 10)),
                                ("text_encoder", None if self.texts is None
                                 else self.texts.pid,
                                 max(1, priority - 12))):
            if isinstance(pid, int):
                got[name] = set_fifo(prio, pid, all_threads=True)
        return got

    def _finish(self) -> dict[str, Any]:
        loop = self.loop
        extra: dict[str, Any] = {}
        if loop is not None:
            rp = loop.replanner
            extra = {"final_mode": loop.sup.mode.name, "deadline_misses": loop.clock.misses,
                     "skipped_ticks": loop.clock.skipped_ticks, "planner_requests": rp.requests,
                     "late_replies": rp.late_replies, "planner_dead": rp.dead,
                     "commands_applied": len(loop.commands.applied),
                     "commands_malformed": 0 if self.server is None else self.server.malformed,
                     "command_channel": None if self.server is None
                     else dataclasses.asdict(self.server.stats())}
        extra["emulator"] = _emulator_kind(self.backend)
        # the physics broke down (also after the supervisor stopped looking, e.g. a robot
        # flung into DAMPING): the summary says so (hal/mujoco_stability.py)
        extra["emulator_instability"] = (self.backend.instability
                                         if self.backend is not None else None)
        extra["placement"] = self.placement
        # the loop thread's scheduling in real time: "SCHED_FIFO N", "refused: …" or normal
        extra["scheduling"] = (None if self.config.lockstep else {
            "loop": self.recorder.meta.get("rt_priority", "normal"),
            **self.recorder.meta.get("rt_priority_others", {})})
        wd = self.watchdog
        extra["watchdog"] = None if wd is None else {
            "bound_s": wd.bound_s, "busy_bound_s": wd.busy_bound_s, "tripped": wd.tripped,
            "damp_sent": wd.damp_sent, "tripped_after_s": wd.tripped_after_s}
        extra["engine"] = getattr(self.models, "engine", None) if self.config.policy is None \
            else None
        stats = getattr(self.backend, "realtime_stats", None)
        if extra["emulator"] in ("process", "thread") and callable(stats):
            try:
                extra["emulator_realtime"] = dataclasses.asdict(stats())
            except Exception as exc:  # a dead emulator process: say so, keep the summary
                extra["emulator_realtime"] = {"error": str(exc)}
        extra["startup_s"] = self.startup.summary()
        extra["planner_startup_s"] = ({k: round(v, 3) for k, v in self.worker.startup_s.items()}
                                      if self.worker is not None else None)
        extra["active_after_s"] = self._active_after_s()
        if self.profiler is not None:
            extra["profile"] = self.profiler.summary(self.robot.control_dt_s)
            if self.recorder.out_dir is not None and self.recorder.summary is None:
                self.recorder.out_dir.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(self.recorder.out_dir / "profile.npz",
                                    **self.profiler.arrays())  # type: ignore[arg-type]  # numpy stubs: ** may fill allow_pickle
        if self.reach is not None and self.recorder.summary is None:
            extra["reaching"] = self.reach.summary(self.recorder.arrays(), self.config.duration_s,
                                                   self.robot.control_dt_s)
            if self.recorder.out_dir is not None:
                self.recorder.out_dir.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(self.recorder.out_dir / "reaching.npz",
                                    **self.reach.arrays())  # type: ignore[arg-type]  # numpy stubs: ** may fill allow_pickle
        refiner = self.loop.refiner if self.loop is not None else None
        if refiner is not None and self.recorder.summary is None:
            extra["reach_refine"] = {"max_share": round(refiner.max_weight, 3)}
        return self.recorder.finish(extra)

    def _active_after_s(self) -> float | None:
        """Run time from the first tick to ACTIVE (the ramp to the default pose and the
        hold before tracking starts), or ``None`` if the run never got there."""
        a = self.recorder.arrays()
        if not len(a["tick"]):
            return None
        for e in self.recorder.events:
            if e["kind"] == "state" and e.get("to") == "ACTIVE":
                return round((e["tick"] - int(a["tick"][0])) * self.robot.control_dt_s, 3)
        return None

    def close(self) -> None:
        """Close everything (idempotent): damping first (latched, if the backend is
        connected), then the command channel, planner worker (joins up to 4 s), video,
        localisation, the HAL, then write the run directory."""
        if self.watchdog is not None:
            self.watchdog.stop()
        if self.backend is not None and self.backend.connected and (
                self.loop is None or not self.loop.done):
            self.backend.damp("runtime closed before the loop ended")
        for part in (self.server, self.texts, self.worker, self._video, self.reach):
            if part is not None:
                try:
                    part.close()
                except Exception:
                    pass
        self.server = self.worker = self._video = self.texts = None
        if self.backend is not None:
            self.backend.close()
        if self.summary is None and self.loop is not None:
            self.summary = self._finish()
        self.recorder.close()  # run.mcap of a run that never started its loop


def _chain(hooks: list[Any]) -> Any:
    """One ``on_tick`` from several (``None`` for none)."""
    if not hooks:
        return None
    if len(hooks) == 1:
        return hooks[0]

    def on_tick(k: int) -> None:
        for hook in hooks:
            hook(k)
    return on_tick


def _caption(loop: ControlLoop) -> Any:
    """The video's overlay: run time, the supervisor's mode, the command."""

    def caption(tick: int) -> str:
        s = loop.status()
        target = loop.commands.target_w
        what = (f'"{s.text}"' if s.text else "") + (
            f"  target ({target[0]:.2f}, {target[1]:.2f}, {target[2]:.2f}) m"
            if target is not None else "")
        return f"t {s.run_time_s:6.2f} s   {s.mode}   {what}".rstrip()

    return caption


def _emulator_kind(backend: RobotBackend | None) -> str | None:
    """Where the emulator's physics ran: ``process``, ``thread`` (real time, in the loop's
    process), ``lockstep``, or ``None`` for a backend that is no emulator."""
    inproc = sys.modules.get("rbfm_sdk.hal.mujoco_backend")  # not imported: no emulator
    if inproc is not None and isinstance(backend, inproc.MujocoBackend):
        return "lockstep" if backend.lockstep else "thread"
    proc = sys.modules.get("rbfm_sdk.hal.mujoco_process")
    if proc is not None and isinstance(backend, proc.MujocoProcessBackend):
        return "process"
    return None


def run_once(config: RunConfig, models: ModelSource | None = None) -> dict[str, Any]:
    """Build, run and close a runtime; return its summary."""
    with Runtime(config, models) as rt:
        return rt.run()


def first_tick_reflecting(arrays: dict[str, np.ndarray], cmd_seq: int) -> int | None:
    """Index (into the per-tick arrays) of the first executed tick whose reference blends a
    prediction planned with command ``cmd_seq`` or later, or ``None``."""
    hits = np.flatnonzero(arrays["cmd_seq"] >= cmd_seq)
    return int(hits[0]) if hits.size else None


