"""Assembling a run: the parts of a :class:`~rbfm_sdk.runtime.runner.Runtime` built from
its :class:`~rbfm_sdk.runtime.run_config.RunConfig` (:func:`open_runtime`), the warm-ups
before the first tick, and the small factories it uses (backend, clock, reaching, reach
refiner, pushes)."""

from __future__ import annotations

import dataclasses
import gc
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal import create_backend
from rbfm_sdk.hal.base import Pushable, RobotBackend
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import ArmSharing, Tracker
from rbfm_sdk.runtime.chunks import ChunkBuffer
from rbfm_sdk.runtime.clock import Clock, StepClock, WallClock
from rbfm_sdk.runtime.command_model import parse_script
from rbfm_sdk.runtime.command_server import CommandServer
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.command_text import TextService
from rbfm_sdk.runtime.loop import ControlLoop
from rbfm_sdk.runtime.models_source import BundleModels, ModelSource
from rbfm_sdk.runtime.planner_worker import make_worker
from rbfm_sdk.runtime.reach_refine import ReachRefiner
from rbfm_sdk.runtime.recording import bundle_hashes
from rbfm_sdk.runtime.reference import ReferencePlayer, VelocityReference, load_reference
from rbfm_sdk.runtime.replan import PlanSource, Replanner
from rbfm_sdk.runtime.run_config import Push
from rbfm_sdk.runtime.safety import Supervisor, Watchdog
from rbfm_sdk.runtime.summary import run_meta
from rbfm_sdk.runtime.telemetry import preload_plotting
from rbfm_sdk.runtime.video import loop_caption

if TYPE_CHECKING:
    from rbfm_sdk.runtime.reaching import ReachSession
    from rbfm_sdk.runtime.runner import Runtime


def open_runtime(rt: Runtime) -> None:
    """Build ``rt``'s parts from its config, in start-up order (each stage marked on
    ``rt.startup``): reference or policy or planner worker, tracker (gains checked before
    anything reaches a motor), HAL, command channel, supervisor, plan source, reaching,
    the loop, watchdog, pushes, video; then the planner's wait, the warm-ups, the HAL's
    connect (last: a real-time backend starts living there) and the recording's start."""
    c, r, mark = rt.config, rt.robot, rt.startup.mark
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
        rt.texts = TextService.for_models(
            rt.models, eager=c.port is not None and not c.lockstep)
        rt.worker = rt.worker_given or make_worker(c.worker, _planner_models(rt),
                                                   torch_threads=c.torch_threads)
        rt.worker.start()  # the planner loads in parallel with everything below
        mark("planner_start")
    else:
        mark("reference_load")
    tracker: Tracker = policy if policy is not None else rt.models.load_tracker()
    source = c.policy or getattr(rt.models, "path", None) or type(tracker).__name__
    r.check_gains(tracker.kp_nm_per_rad, tracker.kd_nm_s_per_rad,
                  f"tracker gains ({source})")  # before connect: nothing reached a motor
    if c.loop_torch_threads > 0 and "torch" in sys.modules:
        import torch  # the tracker's intra-op threads: more only steal the loop's core

        torch.set_num_threads(c.loop_torch_threads)
    if policy is None:
        mark("tracker_load")  # bundle check (manifest, sha256 of every file), engine
    rt.backend = rt.backend_given or _make_backend(rt)
    rt.backend.prepare()  # the emulator process starts while the planner loads
    mark("hal_create")
    commands = CommandState(text=c.text, target_w=c.target_w, cmd_vel=c.cmd_vel,
                            schedule=parse_script(c.script) if c.script else None,
                            encode=None if rt.texts is None else rt.texts.encode_given)
    if rt.texts is not None:
        mark("text_encode")  # the initial and scripted texts (the table answers most)
    if c.port is not None:
        rt.server = CommandServer(commands, c.port, texts=rt.texts,
                                  dt_s=r.control_dt_s)
        rt.server.start()
        mark("command_server")
    clock = _make_clock(rt)
    if c.supervisor.require_imu and not rt.backend.has_imu:
        raise ConfigError(
            f"--hal {rt.backend.name}: this backend has no IMU source (real CAN motors "
            "carry none), so the supervisor could not see a fall (no tilt, no pelvis "
            "height): refusing to run active. Give the robot an IMU source, run the "
            "emulated bank (can: emulator='mujoco'), or, for a robot bolted to a stand "
            "only, SupervisorConfig(require_imu=False)")
    sup = Supervisor(r, c.supervisor, emit=rt.recorder.emit)
    replanner: PlanSource
    if policy is not None:
        replanner = VelocityReference(commands, policy.default_q, r.initial_root_pos_m[2],
                                      n_buf=c.replan.n_buf,
                                      lookahead=max(policy.goal_offsets))
    elif reference is not None:
        replanner = ReferencePlayer(reference, n_buf=c.replan.n_buf)
    else:
        assert rt.worker is not None
        replanner = Replanner(rt.worker, c.replan, dt_s=r.control_dt_s,
                              lockstep=isinstance(clock, StepClock),
                              target_lead_s=getattr(rt.models, "target_lead_s", 0.0),
                              embedding=commands.embedding_for
                              if rt.texts is not None else None)
    reach = _make_reach(rt)
    rt.loop = ControlLoop(
        r, rt.backend, clock, tracker, replanner, sup, ChunkBuffer(c.ensemble),
        rt.recorder, commands, root_source=None if reach is None else reach.root_source,
        target_source=reach.target_source if reach and reach.provides_target else None,
        plan_gate=None if reach is None else reach.plan_gate, profiler=rt.profiler,
        refiner=_make_refiner(rt, reach, commands, tracker)
        if isinstance(replanner, Replanner) else None)
    sc = c.supervisor
    if sc.watchdog_ticks > 0 and (not c.lockstep or sc.watchdog_in_lockstep):
        rt.watchdog = Watchdog(rt.backend, sc.watchdog_ticks * r.control_dt_s,
                               busy_bound_s=max(sc.watchdog_busy_s,
                                                  sc.watchdog_ticks * r.control_dt_s),
                               emit=rt.recorder.emit)
        rt.loop.watchdog = rt.watchdog
    for p in c.pushes:
        rt.loop.at(p.t_s, _push_action(rt, p))
    hooks = [] if reach is None else [reach.on_tick]
    if c.video:
        from rbfm_sdk.runtime.video import VideoRecorder

        rt.video = VideoRecorder(rt.backend, c.video, fps=25,
                                 markers=None if reach is None else reach.markers,
                                 caption=loop_caption(rt.loop))
        hooks.insert(0, rt.video.on_tick)
    rt.loop.on_tick = _chain(hooks)
    rt.recorder.meta.update(run_meta(rt))
    mark("loop_build")  # supervisor, replanner, chunk buffer, reaching, video, the loop
    if c.out_dir is not None and not c.lockstep:  # while the planner loads in its process:
        preload_plotting()  # the exit's timing.png then draws in ~0.3 s, not ~2 s
        mark("plot_import")
    if rt.worker is not None:
        t0 = time.monotonic()
        rt.worker.wait_ready(c.replan.startup_timeout_s)
        rt.recorder.meta["planner_load_s"] = round(time.monotonic() - t0, 3)
        mark("planner_wait")  # what was left of the planner's load in its worker
    _warm_up_texts(rt)
    if not c.lockstep:  # before the robot starts living: in damping it sags meanwhile
        _warm_up_standing(rt, tracker)  # the first call (~0.25 s of TorchScript here)
        mark("tracker_prewarm")
        gc.collect()  # the garbage of the set-up (~0.1 s with torch loaded)
    # connect last: a real-time backend starts living (physics, bus) on connect
    rt.backend.connect()
    if reach is not None:
        reach.open()  # the stream starts with the backend's clock
    mark("hal_connect")
    _warm_up_tracker(rt, tracker)
    mark("tracker_warmup")
    bundle = getattr(rt.models, "path", None) if c.policy is None else None
    rt.recorder.start_recording({"config": dataclasses.asdict(c),
                                 "bundle": bundle_hashes(bundle),
                                 # with the config, what `rbfm-sdk replay` reloads
                                 "models": dataclasses.asdict(rt.models)
                                 if isinstance(rt.models, BundleModels) else None},
                                bundle=bundle)


def _planner_models(rt: Runtime) -> ModelSource:
    """The planner worker's model source: with a text service on the command side the
    worker loads no encoder model of its own (requests carry their embeddings)."""
    if rt.texts is not None and isinstance(rt.models, BundleModels):
        return dataclasses.replace(rt.models, preload_text=False)
    return rt.models


def _warm_up_texts(rt: Runtime) -> None:
    """Real time with a live channel: load the text encoder's model before the robot
    engages, so that a live text is answered in well under a second (encoding only);
    bounded by ``ReplanConfig.startup_timeout_s``. A model that fails to load is said in
    the meta; texts in the table still work and the others are refused with why."""
    t = rt.texts
    if t is None or rt.config.port is None or rt.config.lockstep:
        return
    ready = t.warm(rt.config.replan.startup_timeout_s)
    rt.recorder.meta["text_encoder"] = {
        "ready": ready, "warm_s": None if t.warm_s is None else round(t.warm_s, 3),
        "error": t.error}
    rt.startup.mark("text_encoder_warm")


def _warm_up_standing(rt: Runtime, tracker: Tracker) -> None:
    """Real time: first tracker calls on a made-up standing state, before connect. The
    emulator process lives from connect as a robot does, and the first TorchScript call
    took 0.24 s here: damped meanwhile, the robot sagged 0.15 rad before the first tick
    (the in-process physics thread had stood still for want of the GIL). Best effort:
    the warm-up on the real state below reports a tracker that fails."""
    r = rt.robot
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


def _warm_up_tracker(rt: Runtime, tracker: Tracker) -> None:
    """A few tracker calls on the first real state, so that first-call compilation
    does not land on a tick; the tracker is reset again when ACTIVE starts."""
    assert rt.backend is not None and rt.loop is not None
    state = rt.backend.read_state()
    meas = rt.loop.measurement
    root = meas.root_of(state)
    meas.measure(state)
    goals = np.tile(meas.frame, (len(tracker.goal_offsets), 1))
    tracker.reset(state, root)
    for _ in range(3):
        tracker.act(state, root, goals)


def _make_refiner(rt: Runtime, reach: ReachSession | None, commands: CommandState,
                  tracker: Tracker) -> ReachRefiner | None:
    """The reach refiner of a planned run (:mod:`rbfm_sdk.runtime.reach_refine`): the
    target seen now from the reaching session, else the command's target; none for a
    tracker without ``free_arm_share``."""
    cfg = rt.config.reach_refine
    if cfg is None or not isinstance(tracker, ArmSharing):
        return None
    share = tracker.free_arm_share
    if reach is not None and reach.provides_target:
        target_now = reach.target_now
    else:
        def target_now(state: RobotState) -> np.ndarray | None:
            return commands.target_w
    return ReachRefiner(rt.robot, cfg, target_now, share, rt.robot.control_dt_s)


def _make_reach(rt: Runtime) -> ReachSession | None:
    if rt.config.reaching is None:
        return None
    from rbfm_sdk.runtime.reaching import ReachSession

    assert rt.backend is not None
    rt.reach = ReachSession(rt.config.reaching, rt.robot, rt.backend,
                            lockstep=rt.config.lockstep, emit=rt.recorder.emit)
    return rt.reach


def _make_backend(rt: Runtime) -> RobotBackend:
    c = rt.config
    opts = dict(c.hal_options)
    if c.hal == "mujoco":
        opts.setdefault("lockstep", c.lockstep)
    return create_backend(c.hal, rt.robot, **opts)


def _make_clock(rt: Runtime) -> Clock:
    assert rt.backend is not None
    dt = rt.robot.control_dt_s
    if rt.config.lockstep:
        if not rt.backend.lockstep:
            raise ConfigError(f"--lockstep needs a simulated backend; {rt.backend.name} "
                              f"runs in real time (use --realtime)")
        return StepClock(rt.backend, dt)
    # real time: a backend that is still lockstep (e.g. mock) is paced by the wall clock
    return WallClock(dt, on_tick=rt.backend.advance if rt.backend.lockstep else None)


def _push_action(rt: Runtime, p: Push):
    def act() -> None:
        backend = rt.backend
        if not isinstance(backend, Pushable):
            raise ConfigError(f"--push: backend {rt.config.hal!r} cannot push")
        backend.push(p.body, p.force_n, p.duration_s)
    return act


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
