"""``run.mcap``: the run recorded as it happens, readable after a crash or a SIGKILL.

:class:`McapRecording` writes an `MCAP <https://mcap.dev>`_ file from a writer thread fed by
a bounded queue. The tick path only enqueues (a deque append) the index of the row it has
just written into the :class:`~rbfm_sdk.runtime.telemetry.RunRecorder`'s preallocated arrays
(rows are written once and never changed) or an event's dict; serialisation, compression and
file writes happen in the writer thread. It writes while the loop sleeps: the newest row's
start and compute time say when the tick's work ended and when the next deadline comes, and
the writer takes the interpreter lock only in between (from 1 ms after the work to 3 ms
before the deadline), giving it back for 0.2 ms after every message (a ``sleep(0)`` does not
make a waiting thread take it). With no such gap (lockstep: ticks back to back) it writes
once its queue is half full. A chunk is finished (written and flushed to the OS) every
``flush_s`` in such a gap, at the latest 2 × ``flush_s`` after the previous one. A writer
that falls behind never blocks a tick: when the queue is full the tick's row or the event is
dropped from the recording (it stays in memory and in ``ticks.npz``) and counted
(``summary.json`` ``recording``). :meth:`McapRecording.close` writes the ``run_end``
metadata and the file's summary section; a file cut short (SIGKILL, power loss) ends at its
last flushed chunk.

Channels (JSON messages, ``jsonschema`` schemas, so Foxglove plots them without a plug-in;
``log_time`` is Unix time in ns):

* ``/tick`` — one message per executed tick: ``row`` (index in the run's per-tick arrays;
  a gap is a dropped row), the fields of ``ticks.npz`` (``measured`` / ``reference`` /
  ``command_q`` as arrays, ``reference`` ``null`` where there was none, any other
  non-finite value ``null``) and ``mode_name``.
* ``/events`` — state changes, faults and every other event of ``events.jsonl`` except
* ``/planner/replies`` — the ``replan`` events (a planner reply inserted: latency, compute,
  dropped frames; requests are not emitted by the runtime), and
* ``/commands`` — the ``command`` events (a new text / target command applied, at the
  event's ``tick``); ``applied`` lists the commands of that tick in the order they were
  applied, each with ``live`` (socket or replay; else the script) and what it set, cleared
  or asked (``text``, ``target``, ``cmd_vel``, ``clear``, ``stop``): ``rbfm-sdk replay``
  re-applies the live ones at that tick (:mod:`rbfm_sdk.runtime.replay`).

Metadata records: ``run`` at the start (the :class:`~rbfm_sdk.runtime.runner.RunConfig`,
the bundle's manifest hash and file hashes, ``models``: the
:class:`~rbfm_sdk.runtime.runner.BundleModels` loaded (path, robot, engine, preload_text),
the summary's ``meta``, ``dt_s``) and ``run_end``
at a clean close (the summary's extra sections, final ``meta``, the writer's counts); the
bundle's ``manifest.json`` is attached.

:func:`read_recording` reads a file with mcap's streaming :class:`~mcap.stream_reader.
StreamReader`, chunk CRCs checked, up to where it ends. mcap's ``make_reader(f)`` on a
seekable file picks the seeking reader, which reads the summary section at the end of the
file first: on a file cut short it raises ``EndOfFile`` before yielding a single message
(mcap 1.6.0), so a truncated recording is read front to back instead.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

TICK_TOPIC = "/tick"
EVENTS_TOPIC = "/events"
PLANNER_TOPIC = "/planner/replies"
COMMANDS_TOPIC = "/commands"
EVENT_TOPICS = {"replan": PLANNER_TOPIC, "command": COMMANDS_TOPIC}  # else EVENTS_TOPIC

_TICK, _EVENT = 0, 1
_AFTER_TICK_S = 1e-3  # a tick's telemetry, hooks and watchdog beat after its compute time
_BEFORE_TICK_S = 3e-3  # leave the lock free this long before the loop's next deadline
_NUMBER_OR_NULL = {"type": ["number", "null"]}

_EVENT_FIELDS: dict[str, Any] = {
    "kind": {"type": "string"}, "tick": {"type": "integer"},
    "t_s": {"type": "number", "description": "s since the recorder started"}}
_EVENT_SCHEMA = {"type": "object", "properties": _EVENT_FIELDS,
                 "required": ["kind", "tick", "t_s"], "additionalProperties": True}
_REPLY_SCHEMA = {"type": "object", "properties": {
    **_EVENT_FIELDS, "seq": {"type": "integer"}, "k0": {"type": "integer"},
    "latency_s": {"type": "number"}, "latency_ticks": {"type": "integer"},
    "compute_s": {"type": "number"}, "encode_s": _NUMBER_OR_NULL,
    "dropped": {"type": "integer"}, "used": {"type": "integer"},
    "overlapped": {"type": "integer"}, "warmup": {"type": "boolean"},
    "cmd_seq": {"type": "integer"}}, "required": ["kind", "tick", "t_s"],
    "additionalProperties": True}
_COMMAND_SCHEMA = {"type": "object", "properties": {
    **_EVENT_FIELDS, "seq": {"type": "integer"},
    "text": {"type": ["string", "null"]},
    "target": {"type": ["array", "null"], "items": {"type": "number"}},
    "received_s": _NUMBER_OR_NULL,
    "applied": {"type": "array", "items": {"type": "object", "properties": {
        "live": {"type": "boolean"}, "text": {"type": ["string", "null"]},
        "target": {"type": ["array", "null"], "items": {"type": "number"}},
        "cmd_vel": {"type": ["array", "null"], "items": {"type": "number"}},
        "clear": {"type": "array", "items": {"type": "string"}},
        "stop": {"type": "boolean"}}}}}, "required": ["kind", "tick", "t_s"],
    "additionalProperties": True}


def tick_schema(fields: dict[str, tuple[tuple[int, ...], Any]]) -> dict[str, Any]:
    """The JSON schema of a ``/tick`` message for the recorder's per-tick ``fields``."""
    props: dict[str, Any] = {"row": {"type": "integer"}, "mode_name": {"type": "string"}}
    for name, (shape, dtype) in fields.items():
        scalar = {"type": "integer"} if np.issubdtype(dtype, np.integer) else _NUMBER_OR_NULL
        if shape:
            props[name] = {"type": ["array", "null"] if name == "reference" else "array",
                           "items": scalar, "minItems": shape[0], "maxItems": shape[0]}
        else:
            props[name] = scalar
    return {"type": "object", "title": "rbfm.Tick", "properties": props,
            "required": ["row", *fields]}


@dataclass
class RecordingStats:
    """What the writer did (``summary.json`` ``recording``)."""

    file: str
    ticks_written: int = 0
    ticks_dropped: int = 0
    events_written: int = 0
    events_dropped: int = 0
    chunks_flushed: int = 0
    queue_size: int = 0
    flush_s: float = 0.0
    closed_cleanly: bool = False
    error: str | None = None


class McapRecording:
    """Writes ``path`` from a writer thread (see the module docstring). ``rows()`` returns
    the recorder's live per-tick arrays (row ``i`` is complete when :meth:`tick` is called
    with ``i``); ``fields`` their shapes and dtypes; ``t0_s`` the recorder's monotonic
    start (events' ``t_s`` count from it). ``run_meta``: the ``run`` metadata record."""

    def __init__(self, path: str | Path, rows: Callable[[], dict[str, np.ndarray]],
                 fields: dict[str, tuple[tuple[int, ...], Any]], *, t0_s: float,
                 run_meta: dict[str, Any] | None = None, bundle: str | Path | None = None,
                 dt_s: float = 0.02, queue_size: int = 1024, flush_s: float = 0.5,
                 poll_s: float = 0.02, yield_s: float = 2e-4) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._rows = rows
        self._fields = fields
        self._unix_minus_mono = time.time() - time.monotonic()
        self._t0_s = t0_s
        self.flush_s, self.poll_s, self.yield_s = flush_s, poll_s, yield_s
        self.dt_s = dt_s
        self._last_row = -1  # the newest row enqueued (its timings place the loop's idle time)
        self.stats = RecordingStats(file=self.path.name, queue_size=queue_size, flush_s=flush_s)
        # a deque bounded by hand: append/popleft are atomic, so the tick takes no lock and
        # wakes no thread (a queue.Queue takes its mutex and notifies the writer)
        self._q: collections.deque[tuple[int, Any]] = collections.deque()
        self._queue_size = queue_size
        self._stop = threading.Event()
        self._abandon = threading.Event()
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._writer = Writer(self._file, chunk_size=256 * 1024,
                              compression=CompressionType.ZSTD)
        w = self._writer
        w.start(profile="", library="rbfm-sdk")
        self._channels: dict[str, int] = {}
        for topic, name, schema in (
                (TICK_TOPIC, "rbfm.Tick", tick_schema(fields)),
                (EVENTS_TOPIC, "rbfm.Event", _EVENT_SCHEMA),
                (PLANNER_TOPIC, "rbfm.PlannerReply", _REPLY_SCHEMA),
                (COMMANDS_TOPIC, "rbfm.Command", _COMMAND_SCHEMA)):
            sid = w.register_schema(name=name, encoding="jsonschema",
                                    data=json.dumps(schema).encode())
            self._channels[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                       schema_id=sid)
        w.add_metadata("run", _metadata(run_meta or {}))
        manifest = None if bundle is None else Path(bundle) / "manifest.json"
        if manifest is not None and manifest.is_file():
            now = time.time_ns()
            w.add_attachment(create_time=now, log_time=now, name="bundle/manifest.json",
                             media_type="application/json", data=manifest.read_bytes())
        w.flush()
        self._mode_names = _mode_names()
        self._thread = threading.Thread(target=self._main, name="rbfm-mcap-writer",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ producer side

    def tick(self, row: int) -> None:
        """Row ``row`` of the per-tick arrays is complete (the tick path: one append)."""
        if self._closed:
            return
        if len(self._q) < self._queue_size:
            self._q.append((_TICK, row))
            self._last_row = row
        else:
            self.stats.ticks_dropped += 1

    def event(self, event: dict[str, Any]) -> None:
        """An event (any thread); the dict is not changed afterwards."""
        if self._closed:
            return
        if len(self._q) < self._queue_size:
            self._q.append((_EVENT, event))
        else:
            self.stats.events_dropped += 1

    # ------------------------------------------------------------------ writer thread

    def _main(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        q, abandon = self._q, self._abandon
        try:
            while True:
                stopping = self._stop.is_set()  # read first: what is queued now gets written
                wait = self.poll_s
                while q and not abandon.is_set():
                    idle_for = self._loop_idle_for()
                    if idle_for <= 0.0 and not stopping and len(q) < self._queue_size // 2:
                        wait = -idle_for  # until the loop's next idle time
                        break
                    self._write(q.popleft())
                    # give the interpreter lock back after every message, for long enough
                    # that a waiting loop thread takes it (after a sleep(0) this thread may
                    # take it straight back)
                    time.sleep(self.yield_s)
                now = time.monotonic()
                if stopping or (now >= next_flush and self._loop_idle_for() > 0.0) or \
                        now >= next_flush + self.flush_s:
                    self._writer.flush()
                    self.stats.chunks_flushed += 1
                    next_flush = now + self.flush_s
                if stopping or abandon.is_set():
                    return
                self._stop.wait(min(max(wait, 5e-4), self.poll_s))
        except Exception as exc:  # disk full, ...: the run goes on, the queue fills and drops
            self.stats.error = f"{type(exc).__name__}: {exc}"
            log.error("run recording %s stopped: %s", self.path, self.stats.error)

    def _loop_idle_for(self) -> float:
        """How long the loop still sleeps before its next tick (s, > 0), judged from the newest
        row's start and compute time: the writer works then, not while a tick runs. <= 0:
        minus the time until the loop's next idle time. In lockstep (ticks back to back) the
        loop is never idle: the writer works when half its queue is full."""
        i = self._last_row
        if i < 0:
            return self.poll_s
        a = self._rows()
        start = float(a["t_wall_s"][i])
        busy_until = start + float(a["compute_s"][i]) + _AFTER_TICK_S
        next_tick = start + self.dt_s - _BEFORE_TICK_S
        now = time.monotonic()
        if now < busy_until:
            return now - busy_until
        if now < next_tick:
            return next_tick - now
        following = busy_until + self.dt_s  # the next tick's work done (if it is like this one)
        return now - following if now < following else -5e-4

    def _write(self, item: tuple[int, Any]) -> None:
        kind, payload = item
        if kind == _TICK:
            data, t_mono = self._tick_message(payload)
            topic = TICK_TOPIC
            self.stats.ticks_written += 1
        else:
            data = json.dumps(payload, default=_json_default).encode()
            t_mono = self._t0_s + float(payload.get("t_s", 0.0))
            topic = EVENT_TOPICS.get(payload.get("kind"), EVENTS_TOPIC)
            self.stats.events_written += 1
        t_ns = int((t_mono + self._unix_minus_mono) * 1e9)
        self._writer.add_message(channel_id=self._channels[topic], log_time=t_ns,
                                 publish_time=t_ns, data=data)

    def _tick_message(self, i: int) -> tuple[bytes, float]:
        a = self._rows()
        msg: dict[str, Any] = {"row": int(i)}
        for name in self._fields:
            v = a[name][i]
            if v.ndim:
                msg[name] = _float_list(v) if v.dtype.kind == "f" else v.tolist()
            else:
                x = v.item()
                msg[name] = x if not isinstance(x, float) or np.isfinite(x) else None
        ref = a["reference"][i] if "reference" in a else None
        if ref is not None and np.isnan(ref).all():
            msg["reference"] = None
        if "mode" in msg:
            msg["mode_name"] = self._mode_names.get(msg["mode"], str(msg["mode"]))
        t_mono = float(a["t_wall_s"][i]) if "t_wall_s" in a else time.monotonic()
        return json.dumps(msg, allow_nan=False).encode(), t_mono

    # ------------------------------------------------------------------ closing

    def close(self, end: dict[str, Any] | None = None, *, timeout_s: float = 10.0
              ) -> RecordingStats:
        """Stop taking messages, let the writer drain the queue (up to ``timeout_s``; what
        is still queued then is counted dropped), then write the ``run_end`` metadata
        (``end`` plus the writer's counts) and the summary section. Idempotent."""
        if self._closed:
            return self.stats
        self._closed = True
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self._abandon.set()  # behind by more than timeout_s: stop after this message
            self._thread.join(2.0)
        while self._q:
            kind, _ = self._q.popleft()
            if kind == _TICK:
                self.stats.ticks_dropped += 1
            else:
                self.stats.events_dropped += 1
        if self._thread.is_alive():  # stuck in a write: leave the file as a crash would
            self.stats.error = self.stats.error or "writer thread did not stop"
            return self.stats
        try:
            if self.stats.error is None:
                self.stats.closed_cleanly = True
                self._writer.add_metadata("run_end", _metadata(
                    {**(end or {}), "recording": dataclasses.asdict(self.stats)}))
                self._writer.finish()
        except Exception as exc:
            self.stats.closed_cleanly = False
            self.stats.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._file.close()
        return self.stats


# ---------------------------------------------------------------------- reading


@dataclass
class Recording:
    """A ``run.mcap`` as read: tick messages (decoded dicts, in file order), events (all
    event channels merged, in the order they were emitted), metadata by name, attachment
    names, and whether the file ended cleanly (``complete``) or where it was cut short."""

    ticks: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    complete: bool = False
    truncated: str | None = None  # why reading stopped early (None: the file is whole)


def iter_records(path: str | Path) -> Iterator[Any]:
    """Every record of ``path`` in file order (chunks opened, CRCs checked), through mcap's
    :class:`~mcap.stream_reader.StreamReader`; ends quietly where a file cut short stops
    being readable, after yielding ``("truncated", reason)``."""
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # EndOfFile, struct.error, CRC or zstd error: cut short
                yield ("truncated", f"{type(exc).__name__}: {exc}".rstrip(": "))
                return
            yield record


def read_recording(path: str | Path) -> Recording:
    """Read a ``run.mcap`` (whole or cut short) into a :class:`Recording`."""
    from mcap.records import Attachment, Channel, Footer, Message, Metadata

    out = Recording()
    topics: dict[int, str] = {}
    for record in iter_records(path):
        if isinstance(record, tuple):
            out.truncated = record[1]
        elif isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message):
            topic = topics.get(record.channel_id)
            if topic == TICK_TOPIC:
                out.ticks.append(json.loads(record.data))
            elif topic in (EVENTS_TOPIC, PLANNER_TOPIC, COMMANDS_TOPIC):
                out.events.append(json.loads(record.data))
        elif isinstance(record, Metadata):
            out.metadata[record.name] = {k: json.loads(v) for k, v in record.metadata.items()}
        elif isinstance(record, Attachment):
            out.attachments.append(record.name)
        elif isinstance(record, Footer):
            out.complete = True
    return out


def bundle_hashes(path: str | Path | None) -> dict[str, Any] | None:
    """The bundle at ``path``: its manifest's sha256 and the sha256 the manifest pins for
    every file (``None`` without a manifest)."""
    if path is None:
        return None
    manifest = Path(path) / "manifest.json"
    try:
        raw = manifest.read_bytes()
        files = json.loads(raw).get("files") or {}
    except (OSError, ValueError, AttributeError):
        return None
    return {"path": str(path), "manifest_sha256": hashlib.sha256(raw).hexdigest(),
            "files": {name: entry.get("sha256") for name, entry in files.items()
                      if isinstance(entry, dict)}}


def _metadata(d: dict[str, Any]) -> dict[str, str]:
    """An MCAP metadata record holds strings: every value JSON-encoded."""
    return {str(k): json.dumps(v, default=_json_default) for k, v in d.items()}


def _float_list(v: np.ndarray) -> list[float | None]:
    if np.isfinite(v).all():
        return v.tolist()
    return [x if np.isfinite(x) else None for x in v.tolist()]


def _mode_names() -> dict[int, str]:
    from rbfm_sdk.runtime.safety import Mode

    return {int(m): m.name for m in Mode}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    return str(o)
