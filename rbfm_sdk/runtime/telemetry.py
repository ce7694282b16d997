"""Run recording: every run writes a run directory.

* ``run.mcap`` — the run as it happens (:mod:`rbfm_sdk.runtime.recording`): the per-tick
  record, events, planner replies, commands and the run's configuration with the bundle's
  hashes, JSON messages that Foxglove plots without a plug-in. Written incrementally by a
  writer thread, a chunk every 0.5 s (at the latest 1 s), off the tick's path: a tick only
  enqueues its row's index and the writer works while the loop sleeps; a writer that falls
  behind drops rows from the recording, never delays a tick, and ``summary.json``
  ``recording`` counts what it dropped. Closed cleanly in the runtime's ``finally``; a file
  cut short by a SIGKILL reads up to its last flushed chunk.
  ``rbfm-sdk report RUN_DIR`` (:func:`rebuild_run_dir`) rebuilds ``ticks.npz``,
  ``events.jsonl``, ``summary.json`` and ``timing.png`` from it (through the same
  :meth:`RunRecorder.finish`), also from a recording cut short.
* ``ticks.npz`` — per-tick arrays (index = executed tick, in order): ``tick``,
  ``t_wall_s`` (monotonic at tick start), ``mode`` (:class:`~rbfm_sdk.runtime.safety.Mode`),
  ``lateness_s``, ``compute_s`` (tick start → its work done: command written, request
  posted), ``tracker_s``,
  ``measured`` ``(N, 36)`` and ``reference`` ``(N, 36)`` (world frame; NaN where none),
  ``command_q`` ``(N, 29)``, ``remaining`` (unexecuted planned frames), ``cmd_seq`` (command
  of the newest prediction used; -1 none), ``n_predictions``, ``clamped``.
* ``events.jsonl`` — state changes, faults, replans (latency, dropped frames), commands.
* ``summary.json`` — deadline misses, lateness p50/p99/max, planner latency p50/p99 (the
  first, warm-up reply excluded; request → reply seen by the loop, so in real time it
  includes up to one tick of polling; ``planner_compute_ms`` is the time inside the
  worker), replans, frames dropped, faults, falls, final mode; ``recording``: the rows and
  events written to and dropped from ``run.mcap`` (rebuilt by the report: also what it read,
  whether the file was complete, rows missing).
* ``timing.png`` — lateness, tick compute time, buffer level and planner latency.
* ``profile.npz`` — with ``--profile`` only: every tick's stage times in ns
  (:mod:`rbfm_sdk.runtime.profile`, written by the runtime); ``summary.json`` then has their
  percentiles under ``profile``, and always the start-up stages under ``startup_s``.

The per-tick path only copies into preallocated arrays (grown by doubling when a run
outlives them) and enqueues the row for ``run.mcap``; events are kept in memory; the end-of-run
files are written (and ``run.mcap`` closed) by :meth:`RunRecorder.finish`, which the runtime
calls in a ``finally`` (also on Ctrl-C / SIGTERM).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import FRAME_DIM
from rbfm_sdk.runtime.recording import McapRecording, Recording, read_recording

_FIELDS: dict[str, tuple[tuple[int, ...], Any]] = {
    "tick": ((), np.int64), "t_wall_s": ((), np.float64), "mode": ((), np.int8),
    "lateness_s": ((), np.float64), "compute_s": ((), np.float64),
    "tracker_s": ((), np.float64), "measured": ((FRAME_DIM,), np.float64),
    "reference": ((FRAME_DIM,), np.float64), "command_q": ((29,), np.float64),
    "remaining": ((), np.int32), "cmd_seq": ((), np.int32), "n_predictions": ((), np.int8),
    "clamped": ((), np.int16),
}


def _pct(values: list[float] | np.ndarray, q: float) -> float | None:
    v = np.asarray(values, dtype=np.float64)
    return None if v.size == 0 else float(np.percentile(v, q))


class RunRecorder:
    """Collects one run; ``out_dir=None`` keeps everything in memory only."""

    def __init__(self, out_dir: str | Path | None, *, dt_s: float, capacity: int = 3000,
                 n_joints: int = 29) -> None:
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.dt_s = dt_s
        self.n = 0
        self.events: list[dict[str, Any]] = []
        self.meta: dict[str, Any] = {}
        self.summary: dict[str, Any] | None = None
        self._t0 = time.monotonic()
        self._arrays = {k: np.zeros((capacity, *shape), dtype=dt) for k, (shape, dt)
                        in _FIELDS.items()}
        if n_joints != 29:
            self._arrays["command_q"] = np.zeros((capacity, n_joints))
        self.recording: McapRecording | None = None  # run.mcap, from start_recording()
        # live readers of the stream (rbfm_sdk.view): tick(row) after each row is complete,
        # event(e) for each event; called on the emitting thread, so they must never block
        self.listeners: list[Any] = []

    def start_recording(self, run_meta: dict[str, Any] | None = None, *,
                        bundle: str | Path | None = None, **options: Any) -> None:
        """Start writing ``run.mcap`` in the run directory (no-op in memory only or when
        started): ``run_meta`` goes into its ``run`` metadata record (with ``dt_s`` and
        :attr:`meta`), ``bundle``'s manifest is attached; ``options`` go to
        :class:`~rbfm_sdk.runtime.recording.McapRecording` (``queue_size``, ``flush_s``).
        The events emitted so far are recorded first."""
        if self.out_dir is None or self.recording is not None:
            return
        fields = {k: (v.shape[1:], v.dtype.type) for k, v in self._arrays.items()}
        self.recording = McapRecording(
            self.out_dir / "run.mcap", lambda: self._arrays, fields, t0_s=self._t0,
            run_meta={"dt_s": self.dt_s, **(run_meta or {}), "meta": self.meta},
            bundle=bundle, **{"dt_s": self.dt_s, **options})
        for e in list(self.events):
            self.recording.event(e)
        for i in range(self.n):
            self.recording.tick(i)

    # ------------------------------------------------------------------ recording

    def emit(self, kind: str, tick: int, **fields: Any) -> None:
        """One event (rare things only: transitions, faults, replans, commands)."""
        e = {"kind": kind, "tick": int(tick), "t_s": round(time.monotonic() - self._t0, 6),
             **fields}
        self.events.append(e)
        if self.recording is not None:
            self.recording.event(e)
        for listener in self.listeners:
            listener.event(e)

    def record(self, *, tick: int, t_wall_s: float, mode: int, lateness_s: float,
               compute_s: float, tracker_s: float, measured: np.ndarray,
               reference: np.ndarray | None, command_q: np.ndarray, remaining: int,
               cmd_seq: int, n_predictions: int, clamped: int) -> None:
        if self.n == len(self._arrays["tick"]):
            self._grow()
        a, i = self._arrays, self.n
        a["tick"][i] = tick
        a["t_wall_s"][i] = t_wall_s
        a["mode"][i] = mode
        a["lateness_s"][i] = lateness_s
        a["compute_s"][i] = compute_s
        a["tracker_s"][i] = tracker_s
        a["measured"][i] = measured
        if reference is None:
            a["reference"][i] = np.nan
        else:
            a["reference"][i] = reference
        a["command_q"][i] = command_q
        a["remaining"][i] = remaining
        a["cmd_seq"][i] = cmd_seq
        a["n_predictions"][i] = n_predictions
        a["clamped"][i] = clamped
        self.n += 1
        if self.recording is not None:
            self.recording.tick(i)
        for listener in self.listeners:
            listener.tick(i)

    def _grow(self) -> None:
        self._arrays = {k: np.concatenate([v, np.zeros_like(v)]) for k, v in self._arrays.items()}

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded per-tick arrays (views trimmed to the ticks recorded)."""
        return {k: v[: self.n] for k, v in self._arrays.items()}

    # ------------------------------------------------------------------ summary

    def summarize(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        a = self.arrays()
        replans = [e for e in self.events if e["kind"] == "replan"]
        steady = [e for e in replans if not e.get("warmup")]
        lat_ms = [1e3 * e["latency_s"] for e in steady]
        comp_ms = [1e3 * e["compute_s"] for e in steady]
        dropped = [e["dropped"] for e in replans]
        ms = 1e3
        summary: dict[str, Any] = {
            "ticks": int(self.n),
            "duration_s": round(self.n * self.dt_s, 3),
            "lateness_ms": {"p50": _scaled(_pct(a["lateness_s"], 50), ms),
                            "p99": _scaled(_pct(a["lateness_s"], 99), ms),
                            "max": _scaled(_pct(a["lateness_s"], 100), ms)},
            "tick_compute_ms": {"p50": _scaled(_pct(a["compute_s"], 50), ms),
                                "p99": _scaled(_pct(a["compute_s"], 99), ms),
                                "max": _scaled(_pct(a["compute_s"], 100), ms)},
            "tracker_ms": {"p50": _scaled(_pct(a["tracker_s"][a["tracker_s"] > 0], 50), ms),
                           "p99": _scaled(_pct(a["tracker_s"][a["tracker_s"] > 0], 99), ms)},
            "planner_latency_ms": {"p50": _pct(lat_ms, 50), "p99": _pct(lat_ms, 99),
                                   "max": _pct(lat_ms, 100), "n": len(lat_ms)},
            "planner_compute_ms": {"p50": _pct(comp_ms, 50), "p99": _pct(comp_ms, 99),
                                   "max": _pct(comp_ms, 100)},
            "planner_latency_ticks": {"p50": _pct([e["latency_ticks"] for e in steady], 50),
                                      "max": _pct([e["latency_ticks"] for e in steady], 100)},
            "replans": len(replans),
            "frames_dropped": {"total": int(sum(dropped)),
                               "per_replan_mean": float(np.mean(dropped)) if dropped else None,
                               "per_replan_max": int(max(dropped)) if dropped else None},
            "faults": sum(e["kind"] == "fault" for e in self.events),
            "fault_kinds": sorted({e["fault"] for e in self.events if e["kind"] == "fault"}),
            "falls": sum(e["kind"] == "fault" and e["fault"] == "fall" for e in self.events),
            "planner_failures": sum(e["kind"] == "planner_failure" for e in self.events),
            "starvations": sum(e["kind"] == "starvation" for e in self.events),
            "transitions": [f"{e['from']}->{e['to']}" for e in self.events
                            if e["kind"] == "state"],
        }
        summary.update(extra or {})
        for k, v in summary["lateness_ms"].items():
            summary["lateness_ms"][k] = None if v is None else round(v, 4)
        return summary

    def finish(self, extra: dict[str, Any] | None = None, *, plot: bool = True
               ) -> dict[str, Any]:
        """Write the run directory (once; later calls return the same summary)."""
        if self.summary is not None:
            return self.summary
        self.summary = self.summarize(extra)
        if self.recording is not None:
            stats = self.recording.close({"extra": extra or {}, "meta": self.meta})
            self.summary["recording"] = dataclasses.asdict(stats)
        if self.out_dir is None:
            return self.summary
        self.out_dir.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(self.out_dir / "ticks.npz", **self.arrays())  # type: ignore[arg-type]  # numpy stubs: ** may fill allow_pickle
        with open(self.out_dir / "events.jsonl", "w") as f:
            for e in self.events:
                f.write(json.dumps(e, default=_json_default) + "\n")
        summary = {**self.summary, "meta": self.meta}
        (self.out_dir / "summary.json").write_text(
            json.dumps(summary, indent=2, default=_json_default) + "\n")
        if plot and self.n:
            self._plot(self.out_dir / "timing.png")
        return self.summary

    def close(self) -> None:
        """Close ``run.mcap`` if :meth:`finish` did not (a run that never started)."""
        if self.recording is not None:
            self.recording.close({"meta": self.meta})

    @classmethod
    def from_recording(cls, recording: Recording, out_dir: str | Path | None = None
                       ) -> RunRecorder:
        """A recorder holding what ``recording`` kept (per-tick rows, events, ``meta``),
        writing to ``out_dir``; it records nothing itself."""
        run = recording.metadata.get("run", {})
        end = recording.metadata.get("run_end", {})
        ticks = recording.ticks
        n_joints = len(ticks[0]["command_q"]) if ticks else 29
        rec = cls(out_dir, dt_s=float(run.get("dt_s", 0.02)), capacity=max(1, len(ticks)),
                  n_joints=n_joints)
        for k, v in rec._arrays.items():
            width = v.shape[1:]
            if not ticks:
                continue
            values = [t[k] if t[k] is not None else np.full(width, np.nan) for t in ticks]
            v[: len(ticks)] = np.array(values, dtype=np.float64 if v.dtype.kind == "f"
                                       else v.dtype)
        rec.n = len(ticks)
        rec.events = list(recording.events)
        rec.meta = dict(end.get("meta", run.get("meta", {})))
        return rec

    def _plot(self, path: Path) -> None:
        preload_plotting()
        import matplotlib.pyplot as plt

        a = self.arrays()
        t = (a["tick"] - a["tick"][0]) * self.dt_s
        fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
        ax[0].plot(t, 1e3 * a["lateness_s"], lw=0.6)
        ax[0].set_ylabel("lateness [ms]")
        ax[1].plot(t, 1e3 * a["compute_s"], lw=0.6, label="tick")
        ax[1].plot(t, 1e3 * a["tracker_s"], lw=0.6, label="tracker")
        ax[1].axhline(1e3 * self.dt_s, color="r", lw=0.8, ls="--", label="period")
        ax[1].set_ylabel("compute [ms]")
        ax[1].legend(loc="upper right", fontsize=7)
        ax[2].plot(t, a["remaining"], lw=0.8, label="planned frames left")
        ax[2].plot(t, 10 * a["mode"], lw=0.8, label="mode × 10")
        ax[2].set_ylabel("buffer / mode")
        ax[2].legend(loc="upper right", fontsize=7)
        reps = [e for e in self.events if e["kind"] == "replan"]
        if reps:
            k0 = a["tick"][0]
            ax[3].plot([(e["tick"] - k0) * self.dt_s for e in reps],
                       [1e3 * e["latency_s"] for e in reps], "o", ms=3)
        ax[3].set_ylabel("planner latency [ms]")
        ax[3].set_xlabel("run time [s]")
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)


def rebuild_run_dir(run_dir: str | Path, out_dir: str | Path | None = None, *,
                    plot: bool = True) -> dict[str, Any]:
    """``rbfm-sdk report``: rebuild ``ticks.npz``, ``events.jsonl``, ``summary.json`` and
    ``timing.png`` in ``out_dir`` (default ``run_dir``) from ``run_dir/run.mcap``, whole or
    cut short, through :meth:`RunRecorder.finish`. A clean recording gives back the run's
    summary (its end-of-run sections come from the ``run_end`` record); one cut short, what
    its ticks and events show. ``recording`` in the summary says which."""
    run_dir = Path(run_dir)
    path = run_dir / "run.mcap"
    if not path.is_file():
        raise ConfigError(f"{path}: no such recording (a run directory has run.mcap)")
    recording = read_recording(path)
    if "run" not in recording.metadata:
        raise ConfigError(f"{path}: not a run recording (no 'run' metadata record): "
                          f"{recording.truncated or 'empty'}")
    rec = RunRecorder.from_recording(recording, out_dir if out_dir is not None else run_dir)
    end = recording.metadata.get("run_end", {})
    rows = [t["row"] for t in recording.ticks]
    written = end.get("recording", {})
    read = {"file": path.name, "complete": recording.complete,
            "truncated": recording.truncated, "ticks_read": len(rows),
            "rows_missing": (rows[-1] + 1 - len(rows)) if rows else 0,
            "events_read": len(recording.events), "attachments": recording.attachments,
            "rebuilt_by": "rbfm-sdk report"}
    extra = {**end.get("extra", {}), "recording": {**written, **read}}
    return rec.finish(extra, plot=plot)


def _scaled(v: float | None, s: float) -> float | None:
    return None if v is None else v * s


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def preload_plotting() -> None:
    """Import matplotlib (Agg) for ``timing.png``. The import is most of the plot's cost
    (~1.7 s of ~2 s on the 2-core machine under load): a real-time run pays it while the
    planner loads, so that its exit, also after a fault or a frozen backend, is not held by
    it. Idempotent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - the import is the point
