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

The parts are built by :mod:`rbfm_sdk.runtime.assembly` and the summary written by
:mod:`rbfm_sdk.runtime.summary`; this module runs them (CPU placement and SCHED_FIFO around
the loop) and closes them.
"""

from __future__ import annotations

import gc
import os
import signal
import threading
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk.config import RobotConfig, load_robot_config
from rbfm_sdk.hal import create_backend  # noqa: F401  (the name tests patch; assembly.py calls it)
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.runtime.assembly import open_runtime
from rbfm_sdk.runtime.command_server import CommandServer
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
from rbfm_sdk.runtime.planner_worker import PlannerWorker
from rbfm_sdk.runtime.profile import StartupTimer, TickProfiler
from rbfm_sdk.runtime.run_config import Push, RunConfig  # noqa: F401  (re-exported)
from rbfm_sdk.runtime.safety import Watchdog
from rbfm_sdk.runtime.summary import finish
from rbfm_sdk.runtime.telemetry import RunRecorder

if TYPE_CHECKING:
    from rbfm_sdk.runtime.reaching import ReachSession
    from rbfm_sdk.runtime.video import VideoRecorder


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
        self.backend_given = backend  # the parts given, built otherwise (assembly.py)
        self.worker_given = worker  # a batched engine's planner handle (rbfm_sdk.bench)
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
        self.video: VideoRecorder | None = None

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> Runtime:
        try:
            open_runtime(self)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ running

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
            self.summary = finish(self)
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
        emulator = None if self.backend is None else self.backend.pid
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
        emulator = None if self.backend is None else self.backend.pid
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

    def close(self) -> None:
        """Close everything (idempotent): damping first (latched, if the backend is
        connected), then the command channel, planner worker (joins up to 4 s), video,
        localisation, the HAL, then write the run directory."""
        if self.watchdog is not None:
            self.watchdog.stop()
        if self.backend is not None and self.backend.connected and (
                self.loop is None or not self.loop.done):
            self.backend.damp("runtime closed before the loop ended")
        for part in (self.server, self.texts, self.worker, self.video, self.reach):
            if part is not None:
                try:
                    part.close()
                except Exception:
                    pass
        self.server = self.worker = self.video = self.texts = None
        if self.backend is not None:
            self.backend.close()
        if self.summary is None and self.loop is not None:
            self.summary = finish(self)
        self.recorder.close()  # run.mcap of a run that never started its loop


def run_once(config: RunConfig, models: ModelSource | None = None) -> dict[str, Any]:
    """Build, run and close a runtime; return its summary."""
    with Runtime(config, models) as rt:
        return rt.run()


def first_tick_reflecting(arrays: dict[str, np.ndarray], cmd_seq: int) -> int | None:
    """Index (into the per-tick arrays) of the first executed tick whose reference blends a
    prediction planned with command ``cmd_seq`` or later, or ``None``."""
    hits = np.flatnonzero(arrays["cmd_seq"] >= cmd_seq)
    return int(hits[0]) if hits.size else None


