"""The planner worker: runs planner calls outside the control loop (paper §3.2
"Asynchronous Replanning and Acceleration").

By default it is a separate process (``multiprocessing`` *spawn*): the child loads the
planner (and a text encoder) itself from a picklable :class:`PlannerSource`, applies the
ego-centric reset and answers one :class:`PlanRequest` at a time with a :class:`PlanReply`
in the world frame. A request carries the embedding of its text where the command side
encoded it (the runtime always does: :mod:`rbfm_sdk.runtime.command_text`), so the planner
never waits on an encoder; a bare text (the batched engine, a model source without a
loop-side encoder) is encoded here and cached.
Planner inference and the GIL therefore cannot delay a tick. ``ThreadPlannerWorker`` does
the same on a thread in the loop's process, for comparison.

The loop side never blocks: ``submit()`` posts, ``poll()`` returns a reply or ``None``.
Every planner failure (exception, wrong shape, non-finite output) comes back as a reply
with ``error`` set; a dead process is reported by ``alive``. Once loaded, the worker says how
long its start-up stages took (``startup_s``, measured on its side).
"""

from __future__ import annotations

import abc
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any, Protocol

import numpy as np

from rbfm_sdk.errors import PlannerError
from rbfm_sdk.interfaces import Planner, TextEncoder
from rbfm_sdk.runtime.egocentric import plan_world


class PlannerSource(Protocol):
    """Picklable recipe for the planner side: called once, inside the worker."""

    def load_planner(self) -> tuple[Planner, TextEncoder | None]: ...


@dataclass(frozen=True, kw_only=True)
class PlanRequest:
    """``prefix_w``: the last ``prefix_len`` measured frames ``(P, 36)``, world frame, the
    newest last (the frame measured at tick ``k0``). ``target_w``: ``(3,)`` or ``None``.
    ``frame_w``: the frame whose heading frame the planner plans in, ``None`` for the
    newest of ``prefix_w`` (the ego-centric reset; see ``ReplanConfig.frame``).
    ``text_emb``: the embedding of ``text`` ``(D,)`` float32, ``None``: encode it here."""

    seq: int
    k0: int
    prefix_w: np.ndarray
    text: str | None
    target_w: np.ndarray | None
    cmd_seq: int
    seed: int
    frame_w: np.ndarray | None = None
    text_emb: np.ndarray | None = None


@dataclass(frozen=True, kw_only=True)
class PlanReply:
    """``chunk_w``: frames for ticks ``k0+1 … k0+chunk_len`` ``(C, 36)``, world frame;
    ``None`` with ``error`` set on failure. Times are seconds spent in the worker."""

    seq: int
    k0: int
    cmd_seq: int
    chunk_w: np.ndarray | None
    error: str | None = None
    compute_s: float = 0.0
    encode_s: float = 0.0
    received_s: float = field(default=0.0, compare=False)  # loop-side arrival (monotonic)


class PlanServer:
    """The planner side: ego-centric planning (and a text cache for bare texts), shared by
    both workers and the batched engine."""

    def __init__(self, planner: Planner, encoder: TextEncoder | None) -> None:
        self.planner = planner
        self.encoder = encoder
        self.cache: dict[str, np.ndarray] = {}
        if encoder is not None and encoder.dim != planner.text_dim:
            raise ValueError(f"text encoder {encoder.name!r} gives {encoder.dim}-d embeddings; "
                             f"the planner expects text_dim = {planner.text_dim}")

    def embed(self, text: str | None) -> np.ndarray | None:
        if not text:
            return None
        if self.encoder is None:
            raise ValueError(f"text command {text!r} but this planner has no text encoder")
        emb = self.cache.get(text)
        if emb is None:
            emb = np.array(self.encoder.encode(text), dtype=np.float32)  # own, writable copy
            self.cache[text] = emb
        return emb

    def close(self) -> None:
        """Release what the encoder holds (its process, when it serves from one)."""
        close = getattr(self.encoder, "close", None)
        if callable(close):
            close()

    def serve(self, req: PlanRequest) -> PlanReply:
        t0 = time.perf_counter()
        try:
            emb = req.text_emb if req.text_emb is not None or not req.text \
                else self.embed(req.text)
            t1 = time.perf_counter()
            chunk = plan_world(self.planner, req.prefix_w, emb, req.target_w, req.seed,
                               req.frame_w)
        except Exception as exc:  # any planner failure becomes a reply, never a crash
            return PlanReply(seq=req.seq, k0=req.k0, cmd_seq=req.cmd_seq, chunk_w=None,
                             error=f"{type(exc).__name__}: {exc}",
                             compute_s=time.perf_counter() - t0)
        return PlanReply(seq=req.seq, k0=req.k0, cmd_seq=req.cmd_seq, chunk_w=chunk,
                         compute_s=time.perf_counter() - t0, encode_s=t1 - t0)


class PlannerWorker(abc.ABC):
    """Loop-side handle. ``start()`` then any number of ``submit``/``poll``, ``close()``;
    ``stop()`` before ``close()`` lets the worker wind down while the caller does other
    things (the runtime writes its run directory meanwhile)."""

    kind = "base"

    def __init__(self) -> None:
        self.ready = False
        self.load_error: str | None = None
        self.startup_s: dict[str, float] = {}  # the worker's start-up stages, from "ready"

    @abc.abstractmethod
    def start(self) -> None: ...

    @abc.abstractmethod
    def submit(self, req: PlanRequest) -> None: ...

    @abc.abstractmethod
    def poll(self, timeout_s: float = 0.0) -> PlanReply | None:
        """A reply if one is there (waiting up to ``timeout_s``), else ``None``. Also
        updates ``ready`` / ``load_error`` from the worker's start-up message."""

    @property
    @abc.abstractmethod
    def alive(self) -> bool: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def stop(self) -> None:
        """Ask the worker to end, without waiting for it (:meth:`close` waits); no more
        requests after it. Nothing to do for a worker that holds nothing."""
        return None

    @property
    def pid(self) -> int | None:
        """The worker's own process, if it has one (CPU placement pins it)."""
        return None

    @property
    def exitcode(self) -> int | None:
        """How the worker's process ended (``None``: running, or no process of its own)."""
        return None

    def wait_ready(self, timeout_s: float) -> None:
        """Block until the planner has loaded; :class:`PlannerError` if it failed to load,
        died or took longer than ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self.ready:
            gone = not self.alive
            if gone:
                self.poll(0.0)  # read what it said before it went (its load error)
            if self.load_error is not None:
                raise PlannerError(f"planner failed to load: {self.load_error}")
            if gone:
                raise PlannerError(f"planner worker ({self.kind}) died while loading")
            if time.monotonic() > deadline:
                raise PlannerError(f"planner not ready after {timeout_s} s")
            if self.poll(0.05) is not None:
                raise PlannerError("planner replied before any request")

    def __enter__(self) -> PlannerWorker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _handle(self, msg: tuple[str, Any]) -> PlanReply | None:
        tag, payload = msg
        if tag == "ready":
            self.ready = True
            self.startup_s = dict(payload or {})
            return None
        if tag == "load_error":
            self.load_error = str(payload)
            return None
        reply: PlanReply = payload
        return PlanReply(**{**reply.__dict__, "received_s": time.monotonic()})


def load_server(source: PlannerSource,
                torch_threads: int) -> tuple[PlanServer, dict[str, float]]:
    """The server of ``source`` and the seconds of its start-up stages: ``torch_import``
    (with the thread setting; skipped for a source whose ``engine`` is ``onnx``, which needs
    no torch: 3.7 s of a 5.4 s planner wait on the loaded 2-core machine), ``planner_load``
    (the source's load: bundle check, engine, warm-up) and, where the text encoder says,
    ``text_encoder_load`` (taken out of ``planner_load``, which preloads it)."""
    t0 = time.perf_counter()
    if torch_threads > 0 and getattr(source, "engine", None) != "onnx":
        import torch

        torch.set_num_threads(torch_threads)
    elif torch_threads > 0 and "torch" not in sys.modules:  # for a later import (the encoder)
        os.environ["OMP_NUM_THREADS"] = str(torch_threads)
    t1 = time.perf_counter()
    planner, encoder = source.load_planner()
    t2 = time.perf_counter()
    text_s = getattr(encoder, "load_s", None)
    stages = {"torch_import": t1 - t0, "planner_load": t2 - t1}
    if isinstance(text_s, float) and not getattr(encoder, "loads_elsewhere", False):
        stages["planner_load"] -= text_s
        stages["text_encoder_load"] = text_s
    return PlanServer(planner, encoder), stages




def _process_main(conn: Connection, source: PlannerSource, torch_threads: int) -> None:
    """Entry point of the planner process."""
    try:
        server, stages = load_server(source, torch_threads)
    except Exception as exc:
        conn.send(("load_error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        return
    conn.send(("ready", stages))
    try:
        while True:
            try:
                req = conn.recv()
            except (EOFError, OSError):
                return
            if req is None:
                return
            conn.send(("reply", server.serve(req)))
    finally:
        server.close()


class ProcessPlannerWorker(PlannerWorker):
    """The planner in its own process (``spawn``)."""

    kind = "process"

    def __init__(self, source: PlannerSource, *, torch_threads: int = 1) -> None:
        super().__init__()
        self.source = source
        self.torch_threads = torch_threads
        self._proc: Any = None
        self._conn: Connection | None = None
        self._broken = False
        self._stopping = False

    def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_process_main, args=(child, self.source,
                                                              self.torch_threads),
                                 name="rbfm-planner", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent

    def submit(self, req: PlanRequest) -> None:
        assert self._conn is not None, "start() first"
        try:
            self._conn.send(req)
        except (OSError, ValueError):  # the process is gone: ``alive`` reports it
            self._broken = True

    def poll(self, timeout_s: float = 0.0) -> PlanReply | None:
        conn = self._conn
        if conn is None:
            return None
        try:
            while conn.poll(timeout_s):
                reply = self._handle(conn.recv())
                if reply is not None:
                    return reply
                timeout_s = 0.0
        except (EOFError, OSError):  # the process is gone: ``alive`` reports it
            self._broken = True
            return None
        return None

    @property
    def alive(self) -> bool:
        return self._proc is not None and not self._broken and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else int(self._proc.pid)

    @property
    def exitcode(self) -> int | None:
        if self._proc is None:
            return None
        self._proc.join(timeout=0.5)  # reap it, if it is going
        return self._proc.exitcode

    def stop(self) -> None:
        if self._conn is not None and not self._stopping:
            self._stopping = True
            try:
                self._conn.send(None)  # the process's end: its interpreter's exit ~0.6 s
            except (OSError, ValueError):
                pass

    def close(self) -> None:
        self.stop()
        if self._proc is not None:
            self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None


class ThreadPlannerWorker(PlannerWorker):
    """The same on a thread of the loop's process (for comparison: shares the GIL)."""

    kind = "thread"

    def __init__(self, source: PlannerSource, *, torch_threads: int = 1) -> None:
        super().__init__()
        self.source = source
        self.torch_threads = torch_threads
        self._inbox: queue.Queue[PlanRequest | None] = queue.Queue()
        self._outbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._stopping = False

    def start(self) -> None:
        self._thread = threading.Thread(target=self._main, name="rbfm-planner", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:  # torch threads are process-wide: the tracker shares them
            server, stages = load_server(self.source, self.torch_threads)
        except Exception as exc:
            self._outbox.put(("load_error", f"{type(exc).__name__}: {exc}"))
            return
        self._outbox.put(("ready", stages))
        try:
            while (req := self._inbox.get()) is not None:
                self._outbox.put(("reply", server.serve(req)))
        finally:
            server.close()

    def submit(self, req: PlanRequest) -> None:
        self._inbox.put(req)

    def poll(self, timeout_s: float = 0.0) -> PlanReply | None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                msg = self._outbox.get(timeout=max(0.0, deadline - time.monotonic())) \
                    if timeout_s > 0 else self._outbox.get_nowait()
            except queue.Empty:
                return None
            reply = self._handle(msg)
            if reply is not None:
                return reply
            if time.monotonic() >= deadline:
                return None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        if self._thread is not None and not self._stopping:
            self._stopping = True
            self._inbox.put(None)

    def close(self) -> None:
        self.stop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def make_worker(kind: str, source: PlannerSource, *, torch_threads: int = 1) -> PlannerWorker:
    """``process`` (default) or ``thread``."""
    workers: dict[str, type[ProcessPlannerWorker] | type[ThreadPlannerWorker]] = {
        "process": ProcessPlannerWorker, "thread": ThreadPlannerWorker}
    if kind not in workers:
        raise ValueError(f"planner worker {kind!r}: valid: {', '.join(workers)}")
    return workers[kind](source, torch_threads=torch_threads)
