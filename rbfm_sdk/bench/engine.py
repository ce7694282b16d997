"""The batched lockstep engine (issue 15): many closed-loop episodes step together.

Each episode is a whole :class:`~rbfm_sdk.runtime.runner.Runtime` built from its own
:class:`~rbfm_sdk.runtime.runner.RunConfig` (lockstep): its own emulator (``MjData``),
supervisor, replanner, chunk ensemble, ego-centric reset, pushes, text / target / script
and seed. At every tick the engine runs the three phases of the one control loop
(:meth:`~rbfm_sdk.runtime.loop.ControlLoop.begin_tick`, the tracker,
:meth:`~rbfm_sdk.runtime.loop.ControlLoop.end_tick`) for every live episode, so nothing of
the loop is re-implemented here; only the middle differs:

* **tracker** — every episode's tracker is a copy of one loaded prototype that shares its
  networks (:func:`clone_tracker`). A staged tracker
  (:class:`~rbfm_sdk.interfaces.StagedTracker`) yields its network calls
  (:class:`~rbfm_sdk.interfaces.Infer`); the engine gathers the calls of all live episodes
  into rounds and makes, per round, **one call per network** over the stacked rows where
  that network takes a batch (``batch_models=True``), else one call per episode. With the
  demo bundle (gait blend): round 1 is the RL expert (holosoma's ONNX file has a fixed
  batch of 1: one call per episode), round 2 the BFM tracker (TorchScript takes a batch;
  its ONNX export does not). A tracker that is not staged runs its plain ``act`` per
  episode.
* **planner** — one planner in this process (:class:`PlanPool`); each episode's replanner
  posts to a :class:`PlanHandle` (a :class:`~rbfm_sdk.runtime.planner_worker.PlannerWorker`),
  and after every tick the pool answers all requests posted in it. The exported planners
  (TorchScript and ONNX) plan one request per call (their sampler takes a ``(P, 36)``
  prefix, no batch axis), so that is one call per request. Latency stays modelled in ticks
  (``ReplanConfig.lockstep_latency_ticks``): the reply is delivered at the same tick as in
  ``rbfm-sdk run --lockstep``.

Replanning seams: each episode's chunk buffer reports, at every replan whose chunk lands on
a tick the previous plan covers, the new chunk's first executed frame and the previous
plan's frame for that tick (:attr:`~rbfm_sdk.runtime.chunks.ChunkBuffer.on_seam`); the
engine keeps them per episode (:attr:`Episode.seams`) for the replanning-smoothness metric
(:func:`rbfm_sdk.bench.suite.episode_metrics`). Only replans add to them, not ticks.

Physics steps per episode (in ``begin_tick``, as in the one-at-a-time loop). An episode that
has ended (damped and lingered) leaves the batch; the others go on.

Equality with ``Runtime(RunConfig(lockstep=True))``: with ``batch_models=False`` every
network call is the one-at-a-time call and an episode's measured states are bit-identical to
the runtime's (``tests/test_bench_engine.py``). With ``batch_models=True`` a batched matmul
may round the last bit of a float32 differently from the single-row call, and the closed
loop carries such differences on; the test bounds them (see there).
"""

from __future__ import annotations

import copy
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig, load_robot_config
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.interfaces import Infer, Planner, StagedTracker, TextEncoder, Tracker
from rbfm_sdk.runtime.loop import ControlLoop
from rbfm_sdk.runtime.planner_worker import (
    PlannerWorker,
    PlanReply,
    PlanRequest,
    PlanServer,
    load_server,
)
from rbfm_sdk.runtime.runner import ModelSource, RunConfig, Runtime, resolve_bundle
from rbfm_sdk.runtime.telemetry import RunRecorder


def clone_tracker(proto: Tracker) -> Tracker:
    """A copy of ``proto`` with its own state (histories, filters, phase clocks, scratch
    MuJoCo data) that shares its networks: TorchScript steps and ONNX sessions say so in
    their ``__deepcopy__``; Python modules held as attributes are shared too."""
    memo: dict[int, Any] = {id(m): m for m in list(sys.modules.values())}
    return copy.deepcopy(proto, memo)


class PlanPool:
    """One planner (and text encoder, with its cache) for many episodes. :meth:`handle`
    gives an episode its planner worker; :meth:`serve` answers every request posted since
    the last call, one planner call each (the exported planners take one request a call)."""

    def __init__(self, planner: Planner, encoder: TextEncoder | None) -> None:
        self.server = PlanServer(planner, encoder)
        self.pending: list[tuple[PlanHandle, PlanRequest]] = []
        self.requests = 0
        self.compute_s = 0.0

    def handle(self) -> PlanHandle:
        return PlanHandle(self)

    def serve(self) -> None:
        if not self.pending:
            return
        t0 = time.perf_counter()
        for h, req in self.pending:
            h.inbox.append(self.server.serve(req))  # errors come back as replies
        self.requests += len(self.pending)
        self.pending.clear()
        self.compute_s += time.perf_counter() - t0


class PlanHandle(PlannerWorker):
    """An episode's planner worker inside a :class:`PlanPool`: ``submit`` posts to the
    pool, ``poll`` returns what the pool answered. Ready at once; never dies."""

    kind = "batched"

    def __init__(self, pool: PlanPool) -> None:
        super().__init__()
        self.pool = pool
        self.inbox: list[PlanReply] = []

    def start(self) -> None:
        self.ready = True

    def submit(self, req: PlanRequest) -> None:
        self.pool.pending.append((self, req))

    def poll(self, timeout_s: float = 0.0) -> PlanReply | None:
        if not self.inbox and any(h is self for h, _ in self.pool.pending):
            self.pool.serve()  # asked for before the tick's end (a latency of one tick)
        if not self.inbox:
            return None
        return replace(self.inbox.pop(0), received_s=time.monotonic())

    @property
    def alive(self) -> bool:
        return True

    def close(self) -> None:
        self.inbox.clear()


@dataclass
class _SharedModels:
    """The episodes' model source: trackers cloned from one prototype (the planner lives
    in the engine's :class:`PlanPool`, never loaded per episode)."""

    proto: Tracker
    path: str | None = None
    engine: str | None = None

    def load_planner(self) -> tuple[Planner, TextEncoder | None]:
        raise AssertionError("the batched engine plans in its PlanPool")

    def load_tracker(self) -> Tracker:
        return clone_tracker(self.proto)


@dataclass
class EngineStats:
    """Counts of one :meth:`BatchedEngine.run`: ticks stepped, network calls made and the
    rows they carried (``rows / calls`` is the mean batch), planner requests, and seconds
    spent in building the episodes, stepping, the tracker phase and the planner;
    ``step_cpu_s``: the process's CPU seconds while stepping (on a shared machine the wall
    time swings with other jobs' load, the CPU time much less)."""

    ticks: int = 0
    episode_ticks: int = 0
    tracker_calls: dict[str, int] = field(default_factory=dict)
    tracker_rows: dict[str, int] = field(default_factory=dict)
    planner_requests: int = 0
    setup_s: float = 0.0
    step_s: float = 0.0
    tracker_s: float = 0.0
    planner_s: float = 0.0
    step_cpu_s: float = 0.0


#: one replanning seam: (tick, the new chunk's frame for it, the previous plan's), world
Seam = tuple[int, np.ndarray, np.ndarray]


@dataclass
class Episode:
    """One finished episode: its config, its run summary, its telemetry (in memory:
    ``recorder.arrays()``, ``recorder.events``) and its replanning seams (see the module
    docstring), in tick order."""

    config: RunConfig
    summary: dict[str, Any]
    recorder: RunRecorder
    seams: list[Seam] = field(default_factory=list)


def _collect_seams(rt: Runtime) -> list[Seam]:
    """Hook a list onto ``rt``'s chunk buffer that gathers its seams (copies)."""
    seams: list[Seam] = []
    if rt.loop is not None:
        rt.loop.buffer.on_seam = lambda k, new, old: seams.append((k, new.copy(), old.copy()))
    return seams


class BatchedEngine:
    """See the module docstring. ``models``: a bundle (default: the demo bundle) or any
    :class:`~rbfm_sdk.runtime.runner.ModelSource`; its tracker is loaded once here and
    cloned per episode, its planner once. ``batch_models``: one call per network and round
    over all episodes where the network takes a batch (else one call per episode, which is
    bit-identical to ``rbfm-sdk run --lockstep``)."""

    def __init__(self, models: ModelSource | None = None, *, robot: RobotConfig | None = None,
                 batch_models: bool = True) -> None:
        self.models = models if models is not None else resolve_bundle(None)
        self.robot = robot if robot is not None else load_robot_config()
        self.batch_models = batch_models
        self._pool: PlanPool | None = None
        self._proto: Tracker | None = None
        self.stats = EngineStats()
        self.batchable: dict[str, bool] = {}  # network → takes a batch (seen in a run)
        # id(tracker) → its act_staged (None: not staged), for the running batch
        self._staged: dict[int, Callable[..., Any] | None] = {}

    def _load(self, torch_threads: int) -> None:
        if self._pool is None:
            server, _ = load_server(self.models, torch_threads)
            self._pool = PlanPool(server.planner, server.encoder)
        if self._proto is None:
            self._proto = self.models.load_tracker()

    def run(self, configs: Sequence[RunConfig],
            on_episode: Callable[[int, Episode], None] | None = None,
            on_tick: Callable[[int], None] | None = None) -> list[Episode]:
        """Run one episode per config to its end, all in lockstep together; returns them in
        the order given. ``on_episode(i, episode)``: called as soon as episode ``i`` has
        ended (its runtime closed), so that a caller can save it before the others end.
        ``on_tick(ticks)``: called after every tick with the ticks stepped so far (e.g. a
        progress bar; all episodes start on the same tick).
        Each config must be a lockstep run on a simulated backend with no live command
        channel, video or policy (a ``reference`` motion is tracked open loop: no planner,
        the episode's tracker as in the others). ``rt_priority`` is inert here: the
        runtime sets it only in real time (and its default is no longer ``None``)."""
        for i, c in enumerate(configs):
            bad = [name for name, on in (("lockstep=False", not c.lockstep),
                                         ("port", c.port is not None), ("video", c.video),
                                         ("policy", c.policy))
                   if on]
            if bad:
                raise ConfigError(f"BatchedEngine: episode {i} sets {', '.join(bad)}: the "
                                  "engine runs closed-loop lockstep episodes only")
        stats = self.stats = EngineStats()
        self._staged = {}
        t0 = time.perf_counter()
        self._load(configs[0].torch_threads if configs else 1)
        assert self._pool is not None and self._proto is not None
        shared = _SharedModels(self._proto, getattr(self.models, "path", None),
                               getattr(self.models, "engine", None))
        runtimes: list[Runtime] = []
        seams: list[list[Seam]] = []
        try:
            for c in configs:
                rt = Runtime(c, shared, robot=self.robot, worker=self._pool.handle())
                runtimes.append(rt)
                rt.__enter__()
                seams.append(_collect_seams(rt))
            for rt in runtimes:
                assert rt.loop is not None
                rt.loop.clock.start()
                rt.startup.mark("first_tick")
            stats.setup_s = time.perf_counter() - t0
            t1, c1 = time.perf_counter(), time.process_time()
            self._step_all(runtimes, seams, on_episode, on_tick)
            stats.step_s = time.perf_counter() - t1
            stats.step_cpu_s = time.process_time() - c1
        except BaseException as exc:
            for rt in runtimes:
                if rt.loop is not None and not rt.loop.done:
                    rt.loop.damp_now(f"{type(exc).__name__} in the batched engine at tick "
                                     f"{rt.loop.tick}: {exc}")
            raise
        finally:
            for rt in runtimes:
                rt.close()  # writes the summary (and the run directory, if any)
        stats.planner_requests = self._pool.requests
        stats.planner_s = self._pool.compute_s
        self._pool.requests, self._pool.compute_s = 0, 0.0
        return [Episode(config=rt.config, summary=rt.summary or {}, recorder=rt.recorder,
                        seams=sm) for rt, sm in zip(runtimes, seams, strict=True)]

    def _step_all(self, runtimes: list[Runtime], seams: list[list[Seam]],
                  on_episode: Callable[[int, Episode], None] | None = None,
                  on_tick: Callable[[int], None] | None = None) -> None:
        assert self._pool is not None
        live = [rt for rt in runtimes if rt.loop is not None]
        stats = self.stats
        while live:
            loops = [rt.loop for rt in live]
            tracking = [lp for lp, rt in zip(loops, live, strict=True)
                        if lp is not None and lp.begin_tick(rt.config.duration_s)]
            t = time.perf_counter()
            self._track(tracking)
            stats.tracker_s += time.perf_counter() - t
            for lp in loops:
                assert lp is not None
                lp.end_tick()
            self._pool.serve()
            stats.ticks += 1
            stats.episode_ticks += len(live)
            if on_tick is not None:
                on_tick(stats.ticks)
            if on_episode is not None:
                for rt in live:
                    if rt.loop is None or rt.loop.done:
                        rt.close()  # idempotent: run's own close() later is a no-op
                        i = runtimes.index(rt)
                        on_episode(i, Episode(config=rt.config, summary=rt.summary or {},
                                              recorder=rt.recorder, seams=seams[i]))
            live = [rt for rt in live if rt.loop is not None and not rt.loop.done]

    # ------------------------------------------------------------------ the tracker phase

    def _track(self, loops: list[ControlLoop]) -> None:
        """Every tracking loop's tracker on its inputs: staged ones in rounds of network
        calls (one per network and round), the others one ``act`` each."""
        t0 = time.perf_counter()
        waiting: list[tuple[ControlLoop, Any, Infer]] = []
        staged = self._staged
        for lp in loops:
            key = id(lp.tracker)
            if key not in staged:  # once per episode: a runtime-checkable Protocol's
                tracker = lp.tracker  # isinstance takes ~10 us, every tick and episode
                staged[key] = tracker.act_staged if isinstance(tracker, StagedTracker) \
                    else None
            act_staged = staged[key]
            if act_staged is None:
                lp.track_now()
                continue
            assert lp.track_inputs is not None
            self._advance(lp, act_staged(*lp.track_inputs), None, None, t0, waiting)
        while waiting:
            groups: dict[int, list[tuple[ControlLoop, Any, Infer]]] = {}
            for item in waiting:
                groups.setdefault(id(item[2].key), []).append(item)
            waiting = []
            for group in groups.values():
                results = self._infer([call for _, _, call in group])
                for (lp, gen, _), (out, error) in zip(group, results, strict=True):
                    self._advance(lp, gen, out, error, t0, waiting)

    @staticmethod
    def _advance(lp: ControlLoop, gen: Any, value: Any, error: BaseException | None,
                 t0: float, waiting: list) -> None:
        """Send ``value`` (or throw ``error``) into ``gen``: it asks for its next network
        call (queued in ``waiting``), or it is done and the loop takes its result."""
        try:
            if error is not None:
                call = gen.throw(error)
            elif value is None:
                call = next(gen)
            else:
                call = gen.send(value)
        except StopIteration as done:
            lp.finish_track(done.value, time.perf_counter() - t0)
        except Exception as exc:  # a tracker failure must not crash the loop
            lp.finish_track(None, time.perf_counter() - t0, exc)
        else:
            waiting.append((lp, gen, call))

    def _infer(self, calls: list[Infer]) -> list[tuple[Any, BaseException | None]]:
        """``(output, error)`` of each of ``calls`` (all of one network): one batched call
        where allowed and possible (its failure fails every caller), else one call each."""
        stats, first = self.stats, calls[0]
        name = _network_name(first)
        self.batchable[name] = first.batch is not None
        n = len(calls)
        if self.batch_models and first.batch is not None and n > 1:
            stats.tracker_calls[name] = stats.tracker_calls.get(name, 0) + 1
            stats.tracker_rows[name] = stats.tracker_rows.get(name, 0) + n
            try:
                stacked = tuple(np.stack([c.args[j] for c in calls])
                                for j in range(len(first.args)))
                out = first.batch(*stacked)
            except Exception as exc:
                return [(None, exc)] * n
            return [(out[i], None) for i in range(n)]
        stats.tracker_calls[name] = stats.tracker_calls.get(name, 0) + n
        stats.tracker_rows[name] = stats.tracker_rows.get(name, 0) + n
        results: list[tuple[Any, BaseException | None]] = []
        for c in calls:
            try:
                results.append((c.fn(*c.args), None))
            except Exception as exc:
                results.append((None, exc))
        return results


def _network_name(call: Infer) -> str:
    """A short name of the network of ``call`` for the stats."""
    kind = type(call.key).__name__
    return {"TorchStep": "tracker (torchscript)", "InferenceSession": "onnx session",
            "function": "tracker (onnx)"}.get(kind, kind)
