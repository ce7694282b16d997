"""The 50 Hz control loop (paper §3.2; appendix "Additional Details").

One tick::

    read HAL → measured 36-dim frame into the state history
             → reference for tick k + the tracker's goal window (tracker.goal_offsets)
             → tracker → safety filter → HAL write
             → post a replan request if due
             → replies from the planner into the chunk buffer, for tick k + 1 on
             → the window of tick k + 1 and the tracker's reference-only work on it
             → telemetry

Between the read and the write the tick does only what depends on the measured state: a
plan is taken into the buffer, and the next tick's reference prepared, after the write
(a reply that arrives while the loop waits for its next tick is taken at the end of that
tick, one tick later than at its start would be; in lockstep the reply whose modelled
arrival is tick k + 1 is taken at the end of tick k, for the same tick as before). The loop
never waits for the planner (in lockstep it waits only for a reply whose modelled arrival
tick has come — simulated time stands still meanwhile). Buffers on this path are
preallocated; the only per-tick allocations are the small command arrays the HAL keeps.
No string formatting or logging happens per tick; rare things become telemetry events.

With a :class:`~rbfm_sdk.runtime.profile.TickProfiler` (``rbfm-sdk run --profile``) each
tick is split into the stages of :data:`~rbfm_sdk.runtime.profile.STAGES`; without one the
loop laps a profiler that does nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import CommandError, HalError
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import JointCommand, RobotState, RootPose
from rbfm_sdk.interfaces import TargetAware, Tracker
from rbfm_sdk.motion import FRAME_DIM, PREFIX_LEN
from rbfm_sdk.runtime.chunks import ChunkBuffer
from rbfm_sdk.runtime.clock import Clock
from rbfm_sdk.runtime.command_model import command_fields
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.goal_window import GoalWindow
from rbfm_sdk.runtime.measurement import Measurement, RootSource
from rbfm_sdk.runtime.plan_intake import receive_plan
from rbfm_sdk.runtime.profile import (
    HOOKS,
    HOUSEKEEPING,
    MEASURE,
    NULL_PROFILER,
    PREPARE,
    READ,
    RECEIVE,
    REFERENCE,
    REPLAN,
    SAFETY,
    TELEMETRY,
    TRACKER_OTHER,
    WRITE,
    Profiler,
    attach_tracker,
)
from rbfm_sdk.runtime.reach_refine import ReachRefiner
from rbfm_sdk.runtime.replan import PlanSource
from rbfm_sdk.runtime.safety import Mode, Supervisor, Watchdog
from rbfm_sdk.runtime.state_history import StateHistory
from rbfm_sdk.runtime.telemetry import RunRecorder

TargetSource = Callable[[RobotState], np.ndarray | None]


@dataclass(frozen=True, kw_only=True)
class LoopStatus:
    """A snapshot for a console status line (read from another thread)."""

    tick: int
    mode: str
    run_time_s: float
    remaining: int
    replans: int
    misses: int
    lateness_ms: float
    text: str | None
    faults: int


class ControlLoop:
    """Runs the tick above on ``clock`` until stopped. Parts are built by the caller (see
    :mod:`rbfm_sdk.runtime.assembly` and ``examples/embed_runtime.py``); the read and the
    measured frame are :class:`~rbfm_sdk.runtime.measurement.Measurement`'s, the tracker's
    goals :class:`~rbfm_sdk.runtime.goal_window.GoalWindow`'s.

    ``root_source(state)``: the root pose of every state (e.g. localisation), preferred to
    the state's own ground truth; without it, ``state.root``. ``target_source(state)``: the
    target (world, (3,) or ``None``) of each planner request, read when the request is
    posted (a moving target becomes one static target per replan, §3.2); without it, the
    command's target. ``plan_gate(state)``: while it is false no request is posted, so the
    robot holds its default pose (e.g. until localisation has anchored the world frame).
    ``profiler``: splits every tick into stages (:mod:`rbfm_sdk.runtime.profile`); it is
    also handed to the tracker, whose own stages it marks where the tracker splits its
    call. ``watchdog``: beaten at the end of every tick; :meth:`run` starts and stops it
    (:class:`~rbfm_sdk.runtime.safety.Watchdog`: it damps when ticks stop). ``refiner``:
    closes a reach by arm IK on the goal window
    (:class:`~rbfm_sdk.runtime.reach_refine.ReachRefiner`), updated after each write."""

    def __init__(
        self,
        robot: RobotConfig,
        backend: RobotBackend,
        clock: Clock,
        tracker: Tracker,
        replanner: PlanSource,
        supervisor: Supervisor,
        buffer: ChunkBuffer,
        recorder: RunRecorder,
        commands: CommandState,
        *,
        root_source: RootSource | None = None,
        target_source: TargetSource | None = None,
        plan_gate: Callable[[RobotState], bool] | None = None,
        auto_engage: bool = True,
        linger_ticks: int = 10,
        stop_timeout_s: float = 5.0,
        profiler: Profiler | None = None,
        watchdog: Watchdog | None = None,
        refiner: ReachRefiner | None = None,
    ) -> None:
        self.robot, self.backend, self.clock = robot, backend, clock
        self.tracker, self.replanner, self.sup = tracker, replanner, supervisor
        self.buffer, self.rec, self.commands = buffer, recorder, commands
        self.target_source = target_source
        self.plan_gate = plan_gate
        self.auto_engage = auto_engage
        self.linger_ticks = linger_ticks
        self.stop_timeout_s = stop_timeout_s
        self.profiler: Profiler = NULL_PROFILER if profiler is None else profiler
        self.watchdog = watchdog  # beaten at the end of every tick (started by the caller)
        self.refiner = refiner
        if self.profiler.enabled:
            attach_tracker(tracker, self.profiler)
        self.history = StateHistory(PREFIX_LEN)
        supervisor.on_hold = buffer.clear
        self.measurement = Measurement(robot, backend, recorder, root_source)
        self.window = GoalWindow(tracker, supervisor, buffer, refiner)
        # told whether a request has a target
        self._set_target: Callable[[bool], None] | None = (
            tracker.set_target if isinstance(tracker, TargetAware) else None)
        self._ref = np.zeros(FRAME_DIM)
        self._pushes: list[tuple[float, Callable[[], None]]] = []
        self._stop_reason: str | None = None
        self._stop_tick = -1
        self._damping_since = -1
        self.tick = -1
        self.done = False
        # this tick, between the phases of step() (begin_tick / finish_track / end_tick)
        self.track_inputs: tuple[RobotState, RootPose, np.ndarray] | None = None
        self._tick_state: RobotState | None = None
        self._fresh = False
        self._have_ref = False
        self._q_track: np.ndarray | None = None
        self._tracker_s = 0.0
        self._t_wall = 0.0
        self._t0 = 0.0
        self.on_tick: Callable[[int], None] | None = None  # e.g. a video recorder

    @property
    def root_source(self) -> RootSource | None:
        return self.measurement.root_source

    @property
    def frame(self) -> np.ndarray:
        """The last measured frame (36,) (the initial pose before the first)."""
        return self.measurement.frame

    # ------------------------------------------------------------------ control

    def at(self, t_s: float, action: Callable[[], None]) -> None:
        """Run ``action`` at the first tick at or after run time ``t_s`` (e.g. a push)."""
        self._pushes.append((t_s, action))
        self._pushes.sort(key=lambda p: p[0])

    def stop(self, reason: str) -> None:
        """Ask for a controlled stop (STOPPING → DAMPING); safe from other threads."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def status(self) -> LoopStatus:
        return LoopStatus(tick=self.tick, mode=self.sup.mode.name, run_time_s=self.clock.now_s(),
                          remaining=self.buffer.remaining_after(self.tick),
                          replans=self.replanner.requests, misses=self.clock.misses,
                          lateness_ms=1e3 * self.clock.lateness_s, text=self.commands.text,
                          faults=self.sup.faults)

    def run(self, duration_s: float | None = None) -> None:
        """Tick until the run is over: after ``duration_s`` (or a stop), the supervisor
        ramps down and damps; the loop ends ``linger_ticks`` into DAMPING. An exception that
        escapes a tick damps the backend first (:meth:`damp_now`), then propagates."""
        if self.watchdog is not None:
            self.watchdog.start()
        self.clock.start()
        try:
            while not self.done:
                self.step(duration_s)
        except BaseException as exc:
            self.damp_now(f"{type(exc).__name__} escaped tick {self.tick}: {exc}")
            raise
        finally:
            if self.watchdog is not None:
                self.watchdog.stop()

    def damp_now(self, reason: str) -> bool:
        """Damp the backend at once (latched; any thread) and report it; before any clean-up
        when the loop crashes. Returns whether damping was sent."""
        sent = self.backend.damp(reason)
        self.rec.emit("damped", self.tick, reason=reason, sent=sent)
        return sent

    # ------------------------------------------------------------------ one tick

    def step(self, duration_s: float | None = None) -> None:
        """One tick: :meth:`begin_tick`, the tracker (:meth:`track_now`), :meth:`end_tick`.
        A batched engine (:mod:`rbfm_sdk.bench.engine`) runs the same three phases for many
        loops, with one network call for all of them in the middle."""
        if self.begin_tick(duration_s):
            self.track_now()
        self.end_tick()

    def begin_tick(self, duration_s: float | None = None) -> bool:
        """The tick up to the tracker: wait for the tick (lockstep: physics advances),
        housekeeping, read, measure, this tick's reference and the tracker's goal
        window. Returns whether the tracker is to run this tick; then its
        inputs are :attr:`track_inputs` and its result goes to :meth:`finish_track`."""
        k = self.clock.wait()
        prof = self.profiler
        prof.begin(k)
        self._t_wall = time.monotonic()
        self._t0 = time.perf_counter()
        self.tick = k
        sup = self.sup
        sup.begin_tick(k)
        wd = self.watchdog
        if wd is not None and wd.tripped is not None:
            sup.watchdog_tripped(wd.tripped)
        now_run_s = self.clock.now_s()
        self._housekeeping(k, now_run_s, duration_s)
        prof.lap(HOUSEKEEPING)
        meas = self.measurement
        state = meas.read(k)
        prof.lap(READ)
        fresh = sup.check_state(state, self.backend.clock_s())
        if fresh:
            assert state is not None
            meas.measure(state)
            sup.root_status(meas.root_held)
            self.history.push(meas.frame)
            if sup.mode is Mode.PASSIVE and self.auto_engage and self._stop_reason is None:
                sup.engage(state)
        prof.lap(MEASURE)
        self._have_ref = self.buffer.take(k, self._ref)
        sup.update_reference(self._have_ref, state)
        prof.lap(REFERENCE)
        self._tick_state, self._fresh = state, fresh
        self._q_track, self._tracker_s = None, 0.0
        self.track_inputs = None
        if fresh and state is not None and (sup.mode is Mode.ACTIVE or sup.tracks_ramp):
            self.track_inputs = self._track_inputs(state, ramp=sup.mode is not Mode.ACTIVE)
            return True
        return False

    def track_now(self) -> None:
        """The tracker on :attr:`track_inputs`, one call (the one-at-a-time loop)."""
        assert self.track_inputs is not None
        state, root, goals = self.track_inputs
        t = time.perf_counter()
        try:
            q = self.tracker.act(state, root, goals)
        except Exception as exc:  # a tracker failure must not crash the loop
            self.finish_track(None, time.perf_counter() - t, exc)
            return
        self.finish_track(q, time.perf_counter() - t)

    def finish_track(self, q: object, elapsed_s: float,
                     error: BaseException | None = None) -> None:
        """Take the tracker's output ``q`` (or the ``error`` it raised) for this tick."""
        self._q_track, self._tracker_s = self._checked_q(q, error), elapsed_s
        if self.refiner is not None and self._q_track is not None:
            self.refiner.command(self._q_track)
        self.profiler.lap(TRACKER_OTHER)

    def end_tick(self) -> None:
        """The tick after the tracker: safety filter, HAL write, a replan request if due,
        the planner's reply for the next tick, the next tick's window prepared, telemetry,
        hooks, the end check and the watchdog's beat."""
        k, prof, sup = self.tick, self.profiler, self.sup
        state, fresh, have_ref = self._tick_state, self._fresh, self._have_ref
        cmd = sup.command(state, fresh, self._q_track, self.tracker.kp_nm_per_rad,
                          self.tracker.kd_nm_s_per_rad)
        prof.lap(SAFETY)
        self._write(cmd, state)
        prof.lap(WRITE)
        if sup.wants_plans and fresh and (self.plan_gate is None or self.plan_gate(state)):
            remaining = self.buffer.remaining_after(k)
            if self.replanner.due(k, remaining, self.commands.seq):
                assert state is not None
                target = (self.commands.target_w if self.target_source is None
                          else self.target_source(state))
                self.replanner.submit(k, self.history.snapshot(), self.commands.text, target,
                                      self.commands.seq)
                if self._set_target is not None:
                    self._set_target(target is not None)
        prof.lap(REPLAN)
        receive_plan(k + 1, state, self.replanner, sup, self.buffer, self.rec)
        prof.lap(RECEIVE)
        self._prepare_next(k)
        prof.lap(PREPARE)
        self.rec.record(tick=k, t_wall_s=self._t_wall, mode=int(sup.mode),
                        lateness_s=self.clock.lateness_s,
                        compute_s=time.perf_counter() - self._t0, tracker_s=self._tracker_s,
                        measured=self.measurement.frame, reference=self._ref if have_ref else None,
                        command_q=cmd.q_rad, remaining=self.buffer.remaining_after(k),
                        cmd_seq=self.buffer.used_tag, n_predictions=self.buffer.used_n,
                        clamped=sup.clamped)
        prof.lap(TELEMETRY)
        if self.on_tick is not None:
            self.on_tick(k)
        prof.lap(HOOKS)
        self._check_done(k)
        wd = self.watchdog
        if wd is not None:
            wd.beat(k)
        prof.end(HOUSEKEEPING)

    def _prepare_next(self, k: int) -> None:
        """After the command is written: the reach refiner's update from this tick's
        measurement, then the window of tick ``k + 1`` and the tracker's reference-only work
        on it (:meth:`GoalWindow.prepare_next`), off the path from the state's read to the
        command's write. While the loop does not track the plan the refiner's arm is let
        go."""
        active = self.sup.mode is Mode.ACTIVE
        refiner = self.refiner
        if refiner is not None and not active:
            refiner.release()
        elif refiner is not None and self._fresh and self._tick_state is not None:
            refiner.update(self._tick_state, self.measurement.frame)
        self.window.prepare_next(
            k, active, None if self.track_inputs is None else self.track_inputs[1])

    def _housekeeping(self, k: int, now_s: float, duration_s: float | None) -> None:
        while self._pushes and self._pushes[0][0] <= now_s:
            _, action = self._pushes.pop(0)
            action()
            self.rec.emit("push", k)
        if self.commands.poll(now_s, k) or self.commands.polled:  # polled: also a lone stop
            self.rec.emit("command", k, seq=self.commands.seq, text=self.commands.text,
                          target=None if self.commands.target_w is None
                          else self.commands.target_w.tolist(),
                          received_s=self.commands.last_received_s,
                          applied=[command_fields(c, live=live > 0)
                                   for live, c in self.commands.polled])
        if self.commands.stop_requested:
            self.stop("stop command")
        if duration_s is not None and now_s >= duration_s:
            self.stop("duration reached")
        if self._stop_reason is not None and self._stop_tick < 0:
            self._stop_tick = k
            self.sup.request_stop(self._stop_reason, self.measurement.state)

    def _track_inputs(self, state: RobotState,
                      ramp: bool = False) -> tuple[RobotState, RootPose, np.ndarray]:
        """The tracker's inputs on this tick's goal window: the planned reference, or with
        ``ramp`` a stand-in-place reference (measured xy and heading, upright, the ramp's
        joints); the tracker is reset first on the tick ACTIVE begins."""
        root = self.measurement.root_of(state)
        if self.sup.entered_active:
            self.tracker.reset(state, root)
        goals = self.window.this_tick(self.tick, root, ramp)
        self.profiler.lap(REFERENCE)
        return state, root, goals

    def _checked_q(self, q: object, error: BaseException | None) -> np.ndarray | None:
        """The tracker's targets as ``(n_joints,)`` float64, or ``None`` after telling the
        supervisor why not (an exception, a wrong shape)."""
        if error is None:
            try:
                q = np.asarray(q, dtype=np.float64)
            except Exception as exc:
                error = exc
        if error is not None:
            self.sup.tracker_failed(f"{type(error).__name__}: {error}")
            return None
        assert isinstance(q, np.ndarray)
        if q.shape != (self.robot.n_joints,):
            self.sup.tracker_failed(f"tracker returned shape {q.shape}")
            return None
        return q

    def _write(self, cmd: JointCommand, state: RobotState | None) -> None:
        try:
            self.backend.write_command(cmd)
        except (CommandError, HalError) as exc:
            self.sup.write_failed(f"{type(exc).__name__}: {exc}")
            try:
                self.backend.write_command(JointCommand.damping(
                    self.robot, None if state is None else state.q_rad))
            except (CommandError, HalError):
                pass

    def _check_done(self, k: int) -> None:
        if self.sup.terminal:
            if self._damping_since < 0:
                self._damping_since = k
            if k - self._damping_since >= self.linger_ticks:
                self.done = True
        if self._stop_tick >= 0 and (k - self._stop_tick) * self.clock.dt_s > self.stop_timeout_s:
            self.done = True
