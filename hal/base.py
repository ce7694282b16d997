"""The backend base class. It owns the lifecycle; a backend overrides the ``_hooks``.

Contract (checked by ``tests/test_hal_contract.py`` against every backend):

* ``connect()`` then ``read_state()`` / ``write_command()`` any number of times, then
  ``close()``. ``close()`` is idempotent and safe after a failed ``connect()``.
* ``with backend:`` connects and always closes, also on exceptions.
* ``write_command()`` validates against the robot config first: a NaN or out-of-limit
  command raises :class:`~rbfm_sdk.errors.CommandError` and *nothing is sent*.
* ``close()`` of a backend that drives motors sends damping before it lets go.
* Simulated backends implement ``advance(dt_s)`` (lockstep: the caller moves time);
  real ones raise. ``clock_s()`` is the clock the state timestamps are in.
* ``damp(reason)`` may be called from any thread (the runtime's watchdog, a crash handler):
  ``read_state()``, ``write_command()`` and ``damp()`` run their hooks under one I/O lock, so a
  damping command never interleaves with a frame of the control loop's. ``damp()`` latches: from
  then on every ``write_command()`` sends damping instead of what it was given, until
  ``close()`` — a loop that wakes up from a hang cannot stiffen the motors again.
"""

from __future__ import annotations

import abc
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import HalError
from rbfm_sdk.hal.types import JointCommand, RobotState


@dataclass(frozen=True, kw_only=True)
class BackendOptions:
    """Options common to every backend; backends subclass this (frozen, kw_only)."""


class RobotBackend(abc.ABC):
    """Base of every HAL backend. Subclasses set ``name`` and ``Options`` and the hooks."""

    name: ClassVar[str] = "base"
    Options: ClassVar[type[BackendOptions]] = BackendOptions
    lockstep: bool = False  # True when the caller advances time with advance()
    has_imu: bool = True  # False: states carry placeholder IMU fields (RobotState.imu False)

    @classmethod
    def for_options(cls, options: BackendOptions) -> type[RobotBackend]:
        """The class that runs ``options`` (:func:`~rbfm_sdk.hal.create_backend` asks):
        ``cls`` itself unless a backend has variants (the emulator's real time runs in a
        process of its own, :mod:`rbfm_sdk.hal.mujoco_process`)."""
        return cls

    def __init__(self, robot: RobotConfig, options: BackendOptions | None = None) -> None:
        self.robot = robot
        self.options = options if options is not None else self.Options()
        if not isinstance(self.options, self.Options):
            raise TypeError(f"{type(self).__name__} takes {self.Options.__name__}")
        self._connected = False
        self._closed = False
        self._io_lock = threading.RLock()  # read / write / damp hooks, from any thread
        self._damp_q: np.ndarray | None = None  # the last command's q (inside the limits)
        self.damped_reason: str | None = None  # set by damp(): damping is latched

    # ------------------------------------------------------------------ lifecycle

    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        if self._closed:
            raise HalError(f"{self.name}: backend was closed; create a new one")
        if self._connected:
            return
        try:
            self._connect()
        except Exception:
            self._safe_close()
            raise
        self._connected = True

    def close(self) -> None:
        """Damp (where motors are driven) and release resources. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._safe_close()

    def _safe_close(self) -> None:
        was_connected, self._connected = self._connected, False
        self._close(was_connected)

    def __enter__(self) -> RobotBackend:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:  # last resort; never raise from a finaliser
        try:
            if getattr(self, "_connected", False):
                self.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ I/O

    def read_state(self) -> RobotState:
        self._require_connected("read_state")
        with self._io_lock:
            return self._read_state()

    def write_command(self, command: JointCommand) -> None:
        self._require_connected("write_command")
        command.validate(self.robot)
        with self._io_lock:
            if self.damped_reason is not None and np.any(command.kp_nm_per_rad):
                command = JointCommand.damping(self.robot, command.q_rad)  # latched
            self._write_command(command)
            self._damp_q = command.q_rad

    def damp(self, reason: str, *, timeout_s: float = 0.5) -> bool:
        """Send damping now and latch it (see the module docstring); safe from any thread.
        Waits up to ``timeout_s`` for an exchange of another thread to finish (a backend's
        I/O is bounded by its own timeouts). Returns whether damping was sent: ``False`` when
        not connected or the lock could not be taken (then the latch still holds)."""
        if self.damped_reason is None:
            self.damped_reason = reason
        if not self._connected or not self._io_lock.acquire(timeout=timeout_s):
            return False
        try:
            if not self._connected:
                return False
            self._write_command(JointCommand.damping(self.robot, self._damp_q))
            return True
        except Exception:  # a dead link: the latch holds, the caller reports it
            return False
        finally:
            self._io_lock.release()

    @property
    def instability(self) -> str | None:
        """Why a simulated backend's physics is no longer trustworthy (the
        :attr:`~rbfm_sdk.hal.types.Fault.EMULATOR_UNSTABLE` detail), once it happened, also
        after the supervisor stopped looking (a robot flung into DAMPING may blow the physics
        up later); ``None`` for a healthy or a real backend."""
        return None

    # ------------------------------------------------------------------ capabilities
    # What a backend can do beyond the contract: declared here with defaults for one that
    # cannot, or (push, rendering, pacing) as the Protocols below this class, which a
    # backend that can satisfies; the runtime asks these instead of probing attributes.

    pid: int | None = None  # the process its physics runs in, if not the caller's (placement)

    def prepare(self) -> None:
        """Start what is slow to start (the emulator's process) ahead of :meth:`connect`, so
        that it overlaps the caller's other set-up; nothing by default."""
        return None

    def emulator(self) -> Any | None:
        """The in-process MuJoCo emulator behind this backend, whose ``model`` / ``data`` /
        ``lock`` hold the simulator's ground truth (reach scoring); ``None`` for a real robot
        or an emulator in another process."""
        return None

    def clock_s(self) -> float:
        """Now, in the clock domain of :attr:`RobotState.timestamp_s`."""
        return time.monotonic()

    def advance(self, dt_s: float) -> None:
        """Move simulated time forward by ``dt_s`` (lockstep backends only)."""
        raise HalError(f"{self.name}: runs in real time; lockstep needs a simulated backend")

    def _require_connected(self, what: str) -> None:
        if not self._connected:
            raise HalError(f"{self.name}: {what}() before connect() (or after close())")

    # ------------------------------------------------------------------ hooks

    @abc.abstractmethod
    def _connect(self) -> None: ...

    @abc.abstractmethod
    def _read_state(self) -> RobotState: ...

    @abc.abstractmethod
    def _write_command(self, command: JointCommand) -> None: ...

    @abc.abstractmethod
    def _close(self, was_connected: bool) -> None:
        """Release resources; if ``was_connected`` and motors are driven, send damping."""


# Capabilities of an emulator, asked with ``isinstance`` where a run needs one (``--push``,
# ``--video``, the summary's pacing); a backend has one by defining the method.


@runtime_checkable
class Pushable(Protocol):
    """A backend that applies a force to a body: ``push(body_name, force_n, duration_s)``,
    ``force_n`` (3,) N in the world frame for ``duration_s`` from now."""

    def push(self, body_name: str, force_n: Sequence[float], duration_s: float) -> None: ...


@runtime_checkable
class Renderable(Protocol):
    """A backend that draws the robot: an offscreen RGB frame ``(height, width, 3)`` uint8,
    ``markers`` (world points) drawn."""

    def render_frame(self, width: int = 320, height: int = 240,
                     markers: Sequence[np.ndarray] = ()) -> np.ndarray: ...


@runtime_checkable
class Paced(Protocol):
    """A real-time emulator that reports its physics pacing so far (a dataclass: real-time
    factor and step lateness)."""

    def realtime_stats(self) -> Any: ...
