"""The planner's replies into the chunk buffer, at the end of a tick (after its write)."""

from __future__ import annotations

from rbfm_sdk.hal.types import RobotState
from rbfm_sdk.runtime.chunks import ChunkBuffer
from rbfm_sdk.runtime.replan import Delivery, PlanSource
from rbfm_sdk.runtime.safety import Supervisor
from rbfm_sdk.runtime.telemetry import RunRecorder


def receive_plan(k: int, state: RobotState | None, replanner: PlanSource, sup: Supervisor,
                 buffer: ChunkBuffer, rec: RunRecorder) -> None:
    """The planner's reply due by tick ``k`` (called at the end of tick ``k − 1``) into
    ``buffer``, or its failure to the supervisor; each reply is a ``replan`` event (one that
    arrives while the supervisor wants no plans is discarded)."""
    delivery, failure = replanner.collect(k)
    if failure is not None:
        sup.planner_failed(failure, state)
    if delivery is not None:
        _deliver(k, delivery, sup, buffer, rec)


def _deliver(k: int, d: Delivery, sup: Supervisor, buffer: ChunkBuffer,
             rec: RunRecorder) -> None:
    r = d.reply
    assert r.chunk_w is not None
    if not sup.wants_plans:
        rec.emit("replan", k, seq=r.seq, k0=r.k0, latency_s=d.latency_s,
                 latency_ticks=d.latency_ticks, compute_s=r.compute_s,
                 dropped=0, used=0, overlapped=0, discarded=True,
                 warmup=r.seq == 1, cmd_seq=r.cmd_seq)
        return
    res = buffer.insert(r.chunk_w, r.k0 + 1, now_tick=k, tag=r.cmd_seq)
    rec.emit("replan", k, seq=r.seq, k0=r.k0, latency_s=d.latency_s,
             latency_ticks=d.latency_ticks, compute_s=r.compute_s,
             encode_s=r.encode_s, dropped=res.dropped_late, used=res.used,
             overlapped=res.overlapped, warmup=r.seq == 1, cmd_seq=r.cmd_seq)
