"""A command's text → its embedding, on the command side, never on the planner's path.

:class:`TextService` owns the run's text encoder in the loop's process (the MiniLM model
itself lives in a child process at the lowest CPU priority: see
:meth:`rbfm_sdk.text.MiniLMTextEncoder.serve_from_process`). The command channel's handler
threads ask it with a deadline (:meth:`TextService.encode`); texts the encoder already
knows (the bundle's table, its cache) are answered at once, the others by one encoder
thread, in order. A text that cannot be encoded in time is refused with the reason
(:class:`TextRefused`) and keeps encoding: sent again, it is answered from the cache. The
runtime encodes scripted and initial texts with :meth:`TextService.encode_now` before the
robot engages, and warms the model (:meth:`TextService.warm`) where a run takes live texts.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from typing import Protocol, runtime_checkable

import numpy as np

from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.interfaces import TextEncoder

MAX_PENDING = 8  # texts waiting for the encoder; more are refused at once
MAX_KEPT = 1024  # embeddings the service keeps of texts the model encoded
WARM_TEXT = "rbfm-sdk text encoder warm-up"  # no bundle table holds it: loads the model


class TextRefused(RbfmError, RuntimeError):
    """A text the service could not encode (in time): the message says why. ``late``:
    refused for time only (the text keeps encoding)."""

    def __init__(self, message: str, *, late: bool = False) -> None:
        super().__init__(message)
        self.late = late


@runtime_checkable
class TableTextEncoder(TextEncoder, Protocol):
    """A text encoder that answers some texts without its model (a table, a cache)."""

    def lookup(self, text: str) -> np.ndarray | None: ...


@runtime_checkable
class CommandTextSource(Protocol):
    """A model source that gives the command side its text encoder (a bundle does:
    :meth:`~rbfm_sdk.runtime.models_source.BundleModels.text_encoder`)."""

    def text_encoder(self) -> TextEncoder: ...


class TextService:
    """See the module docstring. ``encoder``: any
    :class:`~rbfm_sdk.interfaces.TextEncoder` (one with ``lookup``, as
    :class:`~rbfm_sdk.text.MiniLMTextEncoder`, answers its table without the queue).
    ``on_close``: called by :meth:`close` (the encoder's child process ends there);
    ``pid``: that process's pid, if any (the runtime places it)."""

    def __init__(self, encoder: TextEncoder, *, max_pending: int = MAX_PENDING,
                 on_close: Callable[[], None] | None = None,
                 pid: Callable[[], int | None] | None = None) -> None:
        self.encoder = encoder
        self._pid = pid
        self.dim = int(encoder.dim)
        self._lookup = encoder.lookup if isinstance(encoder, TableTextEncoder) else None
        self._max_pending = max_pending
        self._on_close = on_close
        self._lock = threading.Lock()
        self._done: OrderedDict[str, np.ndarray] = OrderedDict()  # the model's, newest last
        self._pending: dict[str, Future[np.ndarray]] = {}
        self._inbox: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self.error: str | None = None  # the warm-up's failure, if any
        self.warm_s: float | None = None
        self.encoded = 0  # texts the model encoded (not the table)

    @classmethod
    def for_models(cls, models: object, *, eager: bool) -> TextService | None:
        """The service over ``models``' encoder (``None`` for a model source that gives
        none: its planner worker encodes bare texts). A bundle's MiniLM model serves from a
        child process at normal priority (a text waits on it: at nice 19 beside a loaded
        2-core machine its load took 15-51 s and one encode seconds), started now with
        ``eager`` (a run that warms it before the robot engages), else on the first text
        the table does not know."""
        if not isinstance(models, CommandTextSource):
            return None
        from rbfm_sdk.text import MiniLMTextEncoder

        encoder = models.text_encoder()
        if not isinstance(encoder, MiniLMTextEncoder):
            return cls(encoder)
        encoder.serve_from_process(start=eager, lowest_priority=False)
        return cls(encoder, on_close=encoder.close, pid=lambda: encoder.pid)

    @property
    def pid(self) -> int | None:
        """The encoder's own process, if it has one and it has started."""
        return None if self._pid is None else self._pid()

    def encode_given(self, text: str) -> np.ndarray:
        """A text given before the run (``--text``, ``--script``, a replay's commands),
        encoded now; :class:`~rbfm_sdk.errors.ConfigError` names it if it cannot be."""
        try:
            return self.encode_now(text)
        except TextRefused as exc:
            raise ConfigError(f"text {text!r}: cannot be encoded before the run: {exc}") from exc

    def known(self, text: str) -> np.ndarray | None:
        """The embedding of ``text`` if it is answered without the model, else ``None``."""
        key = _key(text)
        found = self._lookup(key) if self._lookup is not None else None
        if found is not None:
            return found
        with self._lock:
            return self._done.get(key)

    def encode(self, text: str, timeout_s: float) -> np.ndarray:
        """The embedding of ``text`` ``(dim,)`` float32, read-only, within ``timeout_s``;
        :class:`TextRefused` names why not (the encoder failed, too many texts waiting, or
        not in time: then it keeps encoding and a later call gets it at once)."""
        found = self.known(text)
        if found is not None:
            return found
        future = self._submit(_key(text))
        try:
            return future.result(timeout=max(0.0, timeout_s))
        except TimeoutError:
            raise TextRefused(self._late(text, timeout_s), late=True) from None
        except TextRefused:
            raise
        except Exception as exc:  # the encoder's own failure, named
            raise TextRefused(f"the text encoder failed on {text!r}: {exc}") from exc

    def encode_now(self, text: str) -> np.ndarray:
        """:meth:`encode` without a deadline (scripted texts, before the robot engages)."""
        return self.encode(text, timeout_s=1e9)

    def warm(self, timeout_s: float) -> bool:
        """Load the model now (encode :data:`WARM_TEXT`), waiting up to ``timeout_s``;
        whether it is ready. A failure is kept in :attr:`error` (texts in the table still
        work; the others are refused with it)."""
        t0 = time.monotonic()
        try:
            self.encode(WARM_TEXT, timeout_s)
        except TextRefused as exc:
            if not exc.late:
                self.error = str(exc)
            return False
        self.warm_s = time.monotonic() - t0
        return True

    def close(self) -> None:
        """End the encoder thread and the encoder's process (idempotent)."""
        if self._thread is not None:
            self._inbox.put(None)
            self._thread = None
        on_close, self._on_close = self._on_close, None
        if on_close is not None:
            on_close()

    def _submit(self, key: str) -> Future[np.ndarray]:
        with self._lock:
            if key in self._done:
                done: Future[np.ndarray] = Future()
                done.set_result(self._done[key])
                return done
            future = self._pending.get(key)
            if future is not None:
                return future
            if len(self._pending) >= self._max_pending:
                raise TextRefused(f"busy: {len(self._pending)} texts are waiting for the text "
                                  f"encoder (at most {self._max_pending}); send it again later")
            future = self._pending[key] = Future()
            if self._thread is None:
                self._thread = threading.Thread(target=self._main, name="rbfm-text",
                                                daemon=True)
                self._thread.start()
        self._inbox.put(key)
        return future

    def _main(self) -> None:
        while (key := self._inbox.get()) is not None:
            with self._lock:
                future = self._pending[key]
            try:
                emb = np.array(self.encoder.encode(key), dtype=np.float32)
                if emb.shape != (self.dim,) or not np.all(np.isfinite(emb)):
                    raise ValueError(f"gave shape {emb.shape}, expected ({self.dim},) finite")
                emb.flags.writeable = False
            except Exception as exc:  # noqa: BLE001 - handed to whoever waits, named
                with self._lock:
                    del self._pending[key]
                future.set_exception(exc)
                continue
            with self._lock:
                self._done[key] = emb
                while len(self._done) > MAX_KEPT:
                    self._done.popitem(last=False)
                del self._pending[key]
                self.encoded += 1
            future.set_result(emb)

    def _late(self, text: str, timeout_s: float) -> str:
        what = ("the text encoder is still loading" if self.warm_s is None
                else "the text encoder is busy")
        return (f"not encoded within {timeout_s:.2g} s ({what}); the planner goes on with "
                f"the current command; {text!r} keeps encoding: send it again in a moment")


def _key(text: str) -> str:
    """The text as the encoders key it (whitespace-normalised)."""
    return " ".join(str(text).split())
