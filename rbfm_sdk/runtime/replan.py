"""When to ask the planner, and what to do with its answers (paper §3.2 "Asynchronous
Replanning"): the loop-side half of the planner worker.

* A request is due when fewer than ``n_buf`` unexecuted frames remain (or the command
  changed), the worker is ready and nothing is in flight (one request in flight).
* Real time: replies are polled without blocking and delivered on the tick they arrive.
* Lockstep: planner latency is modelled in ticks so runs are deterministic — a reply is
  delivered at tick ``k0 + d`` with ``d`` fixed, or measured from the reply's compute
  time (``ceil(compute_s / dt)``); the loop blocks on the worker at that tick if needed
  (simulated time does not move meanwhile).
* Failures — an error reply, no reply within ``timeout_s`` (lockstep: within
  ``lockstep_timeout_s`` at the arrival tick), a worker that failed to load or died — are
  returned as a failure string for the supervisor; the loop goes on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rbfm_sdk import config_checks as check
from rbfm_sdk.runtime.planner_worker import PlannerWorker, PlanReply, PlanRequest

#: planning frames of :class:`ReplanConfig` (see there)
FRAMES = ("ego", "start")
#: the largest seed (the planner's noise hashes 64-bit seeds; each request adds its number)
SEED_MAX = 2**32 - 1

#: :func:`lead_point`'s velocity baseline in training (a replan's interval: 40 - 10 frames)
LEAD_BASELINE_S = 0.6
#: a target "moving" faster than this between two requests has jumped (a new command, a
#: re-acquired track): no lead
LEAD_MAX_SPEED_M_S = 1.0


def lead_point(target_w: np.ndarray, earlier_w: np.ndarray, baseline_s: float,
               lead_s: float) -> np.ndarray:
    """Where a target moving in the plane will be ``lead_s`` from now: ``target_w`` plus
    ``lead_s`` times its horizontal velocity over the last ``baseline_s`` (from
    ``earlier_w``, where it was then); a copy of ``target_w`` if it moved faster than
    :data:`LEAD_MAX_SPEED_M_S` (a jump, not a motion). Height is never extrapolated.

    The planner plans toward a static target (the ego-centric reset makes a moving target a
    sequence of static ones, §3.2), so it trails one that moves. A planner trained on follow
    clips labelled with this point (``rbfm-sdk train corpus --follow-lead-s``) is told where
    the target is going, and the runtime asks it with the same point
    (``PlannerConfig.target_lead_s``)."""
    out = np.array(target_w, dtype=np.float64)
    v = (out[:2] - np.asarray(earlier_w, dtype=np.float64)[:2]) / baseline_s
    if lead_s > 0.0 and float(np.hypot(v[0], v[1])) <= LEAD_MAX_SPEED_M_S:
        out[:2] += lead_s * v
    return out


@dataclass(frozen=True, kw_only=True)
class ReplanConfig:
    """``lockstep_latency_ticks``: fixed modelled latency ``d`` (≥ 1), or ``None`` to use
    the measured compute time. ``retry_ticks``: wait after a failure before asking again.
    ``timeout_s``: real time, no reply this long after the request is a failure.
    ``lockstep_timeout_s``: lockstep, how long the loop waits (wall time) for a reply at its
    arrival tick before it is a failure — only a hung planner, so that a lockstep run does
    not depend on how fast the machine is: with the 1 s of ``timeout_s``, a lockstep demo
    run on this project's loaded 2-core machine (replies after 1.5-1.9 s of wall time) had
    two planner failures, and its replay (``rbfm-sdk replay``) differed from the first one
    on.

    ``frame``: where the planner plans. ``"ego"`` (the runtime): in the heading frame of the
    newest measured frame of each request, the ego-centric reset (paper §3.2). ``"start"``:
    in one frame fixed at the episode's start, the heading frame of the newest measured
    frame of the first request (in a lockstep run that engages at once, the first measured
    frame) — the ablation of the reset (``rbfm-sdk bench --systems no-ego-reset``)."""

    n_buf: int = 10
    timeout_s: float = 1.0
    lockstep_timeout_s: float = 30.0
    startup_timeout_s: float = 120.0
    lockstep_latency_ticks: int | None = 3
    replan_on_command: bool = True
    retry_ticks: int = 5
    seed: int = 0
    frame: str = "ego"

    def __post_init__(self) -> None:
        name = "ReplanConfig"
        check.choice(name, "frame", self.frame, FRAMES)
        check.integer(name, "n_buf", self.n_buf, lo=1)
        if self.lockstep_latency_ticks is not None:
            check.integer(name, "lockstep_latency_ticks", self.lockstep_latency_ticks, lo=1)
        for field in ("timeout_s", "lockstep_timeout_s", "startup_timeout_s"):
            check.real(name, field, getattr(self, field), lo=0.0, lo_open=True)
        check.flag(name, "replan_on_command", self.replan_on_command)
        check.integer(name, "retry_ticks", self.retry_ticks, lo=0)
        check.integer(name, "seed", self.seed, lo=0, hi=SEED_MAX)


@dataclass(frozen=True, kw_only=True)
class Delivery:
    """A reply ready for the chunk buffer at this tick (``latency_s``: submit → arrival)."""

    reply: PlanReply
    latency_s: float
    latency_ticks: int


class PlanSource(Protocol):
    """What the control loop needs of whatever fills its chunk buffer: the planner's
    :class:`Replanner`, the open-loop :class:`~rbfm_sdk.runtime.reference.ReferencePlayer`
    or a velocity policy's :class:`~rbfm_sdk.runtime.reference.VelocityReference`."""

    requests: int
    late_replies: int
    dead: bool

    def due(self, k: int, remaining: int, cmd_seq: int) -> bool: ...

    def submit(self, k0: int, prefix_w: np.ndarray, text: str | None,
               target_w: np.ndarray | None, cmd_seq: int) -> object: ...

    def collect(self, k: int) -> tuple[Delivery | None, str | None]: ...


class Replanner:
    """See the module docstring. ``lockstep`` selects the latency model. ``embedding``:
    the embedding of a request's text (the command state's
    :meth:`~rbfm_sdk.runtime.command_state.CommandState.embedding_for`), carried by the
    request so that the planner never encodes; ``None`` or a ``None`` answer: the text
    travels bare."""

    def __init__(self, worker: PlannerWorker, config: ReplanConfig, *, dt_s: float,
                 lockstep: bool, target_lead_s: float = 0.0,
                 embedding: Callable[[str | None], np.ndarray | None] | None = None) -> None:
        self.worker = worker
        self.embedding = embedding
        self.config = config
        self.dt_s = dt_s
        self.lockstep = lockstep
        self.target_lead_s = target_lead_s  # the planner's (PlannerConfig.target_lead_s)
        self._last_target: tuple[int, np.ndarray, int] | None = None  # (k0, target, cmd seq)
        self.seq = 0
        self.requests = 0
        self.failures = 0
        self.late_replies = 0  # replies to requests already given up on (timeouts)
        self.dead = False
        self._in_flight: tuple[int, int, float] | None = None  # (seq, k0, submit monotonic)
        self._held: tuple[PlanReply, int] | None = None  # lockstep: (reply, deliver tick)
        self._retry_at = -1
        self._started_s = time.monotonic()
        self._cmd_seq_planned = -1
        self._start_frame: np.ndarray | None = None  # frame = "start": the fixed frame

    @property
    def in_flight(self) -> bool:
        return self._in_flight is not None

    def due(self, k: int, remaining: int, cmd_seq: int) -> bool:
        if self.dead or self._in_flight is not None or k < self._retry_at:
            return False
        if not self.worker.ready:
            return False
        if remaining < self.config.n_buf:
            return True
        return self.config.replan_on_command and cmd_seq != self._cmd_seq_planned

    def submit(self, k0: int, prefix_w: np.ndarray, text: str | None,
               target_w: np.ndarray | None, cmd_seq: int) -> PlanRequest:
        self.seq += 1
        if self.config.frame == "start" and self._start_frame is None:
            self._start_frame = np.array(prefix_w[-1])
        req = PlanRequest(seq=self.seq, k0=k0, prefix_w=prefix_w, text=text,
                          target_w=self._led(k0, target_w, cmd_seq),
                          cmd_seq=cmd_seq, seed=self.config.seed + self.seq,
                          frame_w=self._start_frame,
                          text_emb=None if self.embedding is None else self.embedding(text))
        self.worker.submit(req)
        self.requests += 1
        self._cmd_seq_planned = cmd_seq
        self._in_flight = (self.seq, k0, time.monotonic())
        return req

    def _led(self, k0: int, target_w: np.ndarray | None, cmd_seq: int) -> np.ndarray | None:
        """The request's target: with ``target_lead_s``, led by its velocity since the
        previous request of the same command (:func:`lead_point`); the first request of a
        command, or one more than 2 baselines after the last, is not led."""
        if target_w is None:
            self._last_target = None
            return None
        target = np.array(target_w, dtype=np.float64)
        last, self._last_target = self._last_target, (k0, target, cmd_seq)
        if self.target_lead_s <= 0.0 or last is None or last[2] != cmd_seq:
            return target
        gap_s = (k0 - last[0]) * self.dt_s
        if not 0.0 < gap_s <= 2.0 * LEAD_BASELINE_S:
            return target
        return lead_point(target, last[1], gap_s, self.target_lead_s)

    def collect(self, k: int) -> tuple[Delivery | None, str | None]:
        """This tick's delivery (or ``None``) and failure (or ``None``)."""
        if self.dead:
            return None, None
        failure = self._check_worker()
        if failure is not None:
            return None, failure
        if self._in_flight is None:
            if self.worker.poll(0.0) is not None:  # keeps start-up messages flowing
                self.late_replies += 1  # an abandoned request answered late: discard
            return None, None
        return self._collect_lockstep(k) if self.lockstep else self._collect_realtime(k)

    def _check_worker(self) -> str | None:
        if self.worker.load_error is not None:
            self.dead = True
            return f"planner failed to load: {self.worker.load_error.splitlines()[0]}"
        if not self.worker.alive:
            self.dead = True
            code = self.worker.exitcode
            return f"planner worker died (exit code {code})"
        if not self.worker.ready:
            self.worker.poll(0.0)
            if time.monotonic() - self._started_s > self.config.startup_timeout_s:
                self.dead = True
                return f"planner not ready after {self.config.startup_timeout_s} s"
        return None

    def _collect_realtime(self, k: int) -> tuple[Delivery | None, str | None]:
        assert self._in_flight is not None
        seq, k0, t_submit = self._in_flight
        reply = self._receive(seq, 0.0)
        if reply is None:
            if time.monotonic() - t_submit > self.config.timeout_s:
                self._in_flight = None
                return None, self._fail(k, f"no reply within {self.config.timeout_s} s")
            return None, None
        self._in_flight = None
        if reply.error is not None:
            return None, self._fail(k, reply.error)
        return Delivery(reply=reply, latency_s=reply.received_s - t_submit,
                        latency_ticks=k - k0), None

    def _collect_lockstep(self, k: int) -> tuple[Delivery | None, str | None]:
        assert self._in_flight is not None
        seq, k0, t_submit = self._in_flight
        if self._held is None:
            fixed = self.config.lockstep_latency_ticks
            if fixed is not None and k < k0 + fixed:
                return None, None
            wait_s = self.config.lockstep_timeout_s
            reply = self._receive(seq, wait_s)
            if reply is None:
                self._in_flight = None
                dead = self._check_worker()
                return None, dead or self._fail(k, f"no reply within {wait_s} s")
            d = fixed if fixed is not None else max(1, math.ceil(reply.compute_s / self.dt_s))
            self._held = (reply, k0 + d)
        reply, deliver_at = self._held
        if k < deliver_at:
            return None, None
        self._held = None
        self._in_flight = None
        if reply.error is not None:
            return None, self._fail(k, reply.error)
        return Delivery(reply=reply, latency_s=reply.compute_s, latency_ticks=k - k0), None

    def _receive(self, seq: int, timeout_s: float) -> PlanReply | None:
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self.worker.poll(min(0.05, max(0.0, deadline - time.monotonic())))
            if reply is None:
                if time.monotonic() < deadline and self.worker.alive:
                    continue
                return None
            if reply.seq == seq:
                return reply
            self.late_replies += 1  # an abandoned request answered late: discard

    def _fail(self, k: int, detail: str) -> str:
        self.failures += 1
        self._retry_at = k + self.config.retry_ticks
        return detail
