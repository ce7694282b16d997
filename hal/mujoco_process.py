"""The emulator in its own process: real-time ``--hal mujoco`` (``MujocoOptions.process``).

Why: in real time the in-process emulator paces its physics on a thread of the control
loop's process (500 steps/s, each ~0.2 ms of MuJoCo plus Python around it), so physics and
the loop take turns at one GIL. On the 2-core machine of issue 14 that cost 14 deadline misses
in 10 s (tick compute p99 21.9 ms for a 20 ms period). A real robot is outside the loop's
process; so is this emulator now.

The child (``multiprocessing`` *spawn*, :mod:`~rbfm_sdk.hal.mujoco_child`) runs the unchanged
:class:`MujocoBackend` in its real-time mode, paced by its
:class:`~rbfm_sdk.hal.mujoco_realtime.RealtimePacer`; after every physics step it publishes
the backend's raw sample (:meth:`MujocoBackend.sample`: the same ``mj_forward``-fresh sample
an in-process read computes) with its ``time.monotonic()`` stamp and the motor temperatures;
before every step it applies the newest command, if there is one. Both travel through one
``multiprocessing.shared_memory`` block (:mod:`~rbfm_sdk.hal.mujoco_shm`: each region a
seqlock, so a read never sees a torn array and neither side ever waits for the other). The
rare operations (reset, push, elastic band, real-time statistics, offscreen frames, close)
go over a pipe.

The loop's side, :class:`MujocoProcessBackend`:

* ``read_state()`` copies the state region once out of preallocated views and builds the
  :class:`RobotState` as the in-process backend does (:func:`build_state`: the same sensor
  noise, drawn here); it never blocks. With nothing new published since the previous read it
  returns that state again; older than a control tick it is flagged :attr:`Fault.STALE`
  (the supervisor repeats its last command), older than :data:`STALE_AFTER_S` or from a dead
  child also :attr:`Fault.MISSING_REPLY` (as the CAN backend flags a motor that did not
  answer): the supervisor damps once it is older than ``safety.stale_state_s``. After the
  child died, ``write_command()`` raises :class:`HalError` naming its exit code, which the
  loop turns into a fault and damping on that tick.
* ``write_command()`` validates, then copies the five arrays into the command region
  (no array allocated).
* A frozen child (stopped by SIGSTOP or a debugger, or hung: :meth:`~MujocoProcessBackend.
  frozen_s`) never holds the caller: the pipe operations give up on it at once, and
  ``close()`` kills it instead of waiting; ``close()`` takes at most :data:`CLOSE_TIMEOUT_S`.
* The child exits when the parent dies (the pipe reaches end-of-file, or its parent pid
  changes) after damping its motors; the parent owns the shared memory and unlinks it on
  every exit path (``close()``, a failed ``connect()``, a dead child); if the parent itself
  is killed, ``multiprocessing``'s resource tracker unlinks it.

Cost: publishing is one ``mj_forward`` per physics step (~0.1 ms here) in the child, which the
loop's process no longer pays at its 50 Hz reads.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Sequence
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.mujoco_child import child_main
from rbfm_sdk.hal.mujoco_options import ElasticBand, MujocoOptions, checked_push
from rbfm_sdk.hal.mujoco_realtime import RealtimeStats
from rbfm_sdk.hal.mujoco_sensors import build_state
from rbfm_sdk.hal.mujoco_shm import CMD_FIELDS, EmulatorBlock, block_size
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

STALE_AFTER_S = 0.06  # 3 control ticks with no new sample: MISSING_REPLY (30 physics steps)
START_TIMEOUT_S = 60.0  # spawn + import mujoco + build the model; ~1-3 s, more when loaded
RPC_TIMEOUT_S = 10.0  # an answering child replies in ~1 ms (a frame: ~10 ms)
FROZEN_AFTER_S = 0.5  # no sample for this long from a stopped child (SIGSTOP): frozen
HUNG_AFTER_S = 2.0  # no sample for this long whatever its state: hung (a busy child's first
# offscreen frame holds its interpreter lock, and so its physics thread, for ~0.5 s here)
CLOSE_TIMEOUT_S = 2.0  # close(): the child's damping handshake and exit, all told
_SEQLOCK_TRIES = 64  # a write is a ~1 µs copy; past this the writer is stopped or dead


class MujocoProcessBackend(RobotBackend):
    """The real-time emulator in its own process (see the module docstring). Made by
    ``create_backend("mujoco", robot, lockstep=False)``; same options and the same extra
    operations as :class:`MujocoBackend` in real time (``push``, ``reset``,
    ``set_elastic_band``, ``realtime_stats``, ``render_frame``); ``pid`` is the child's."""

    name = "mujoco"
    Options = MujocoOptions
    options: MujocoOptions
    lockstep = False

    def __init__(self, robot: RobotConfig, options: MujocoOptions | None = None) -> None:
        super().__init__(robot, options)
        if self.options.lockstep:
            raise ConfigError("mujoco.lockstep = True: the emulator process runs in real time; "
                              "lockstep runs in the caller's process (MujocoBackend)")
        self.commands_sent = 0  # commands written to shared memory for the child
        self.last_command: JointCommand | None = None
        self.pid: int | None = None
        self.bodies: tuple[str, ...] = ()
        self._proc: Any = None
        self._conn: Connection | None = None
        self._shm: shared_memory.SharedMemory | None = None
        self._block: EmulatorBlock | None = None  # the views on the shm block
        self._rpc = threading.Lock()
        self._rng = np.random.default_rng(self.options.seed)
        self._last_seq = 0
        self._last: RobotState | None = None
        self._dead: str | None = None  # why the child is gone, once seen
        self._live = False  # the child's physics runs (it publishes every step)

    # ------------------------------------------------------------------ lifecycle hooks

    def prepare(self) -> None:
        """Start the emulator process and build its model, with physics not yet running
        (``connect()`` starts it, as a robot starts living when it is connected). The runtime
        calls this when it creates the backend, so that the child's start-up (~1.5 s of
        imports and model building here) overlaps the planner's load; ``connect()`` calls it
        if nobody did. ``close()`` ends the child either way."""
        if self._closed:
            raise HalError(f"{self.name}: backend was closed; create a new one")
        if self._proc is not None:
            return
        try:
            self._spawn()
        except BaseException:
            self._close(False)
            raise

    def _spawn(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        self._conn = parent
        proc = ctx.Process(target=child_main, name="rbfm-emulator", daemon=True,
                           args=(child, self.robot, self.options, os.getpid()))
        try:
            proc.start()  # a script needs the ``if __name__ == "__main__":`` guard (spawn)
        finally:
            child.close()
        self._proc = proc
        dims = self._expect("dims", START_TIMEOUT_S)
        n, n_state = self.robot.n_joints, int(dims["n_state"])
        self._nq, self._nv = int(dims["nq"]), int(dims["nv"])
        self.bodies = tuple(dims["bodies"])
        self._shm = shared_memory.SharedMemory(create=True, size=block_size(n_state, n))
        self._block = EmulatorBlock(self._shm.buf, n_state, n)
        self._block.clear()
        self._n_raw = n_state - 1 - n
        parent.send(("attach", self._shm.name))
        self.pid = int(self._expect("ready", START_TIMEOUT_S)["pid"])

    def _connect(self) -> None:
        self.prepare()
        assert self._conn is not None
        self._conn.send(("go", ()))
        t_end = time.monotonic() + START_TIMEOUT_S
        assert self._block is not None
        while self._block.state.count < 2:  # the first published sample
            if not self._proc.is_alive():
                raise HalError(f"mujoco process: {self._death()} before its first state")
            if time.monotonic() > t_end:
                raise HalError(f"mujoco process: no state published in {START_TIMEOUT_S} s")
            time.sleep(0.001)  # (not read here: the caller's first read gets it fresh)
        self._live = True

    def _close(self, was_connected: bool) -> None:
        """Damp, ask the child to close, and end it: within :data:`CLOSE_TIMEOUT_S` in all,
        and at once (SIGKILL) when it is frozen (stopped, hung: see :meth:`frozen_s`), so a
        frozen emulator never holds the caller's exit."""
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        try:
            if was_connected and self._dead is None and self._last is not None:
                # the child damps on close; this covers a child that never reads the pipe
                self._write_command(JointCommand.damping(self.robot, self._last.q_rad))
            frozen = was_connected and self.frozen_s() is not None
            proc = self._proc
            if self._conn is not None and proc is not None and proc.is_alive() and not frozen:
                try:
                    with self._rpc:
                        self._conn.send(("close", ()))
                        self._wait_answer(deadline, check_frozen=was_connected)
                except (OSError, EOFError, ValueError, HalError):
                    pass
            if proc is not None:
                if not frozen:
                    proc.join(timeout=max(0.0, deadline - time.monotonic()))
                if proc.is_alive():
                    proc.kill()  # SIGKILL ends a stopped process too
                    proc.join(timeout=CLOSE_TIMEOUT_S)
        finally:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            self._release_shm()

    def _release_shm(self) -> None:
        shm, self._shm = self._shm, None
        if shm is None:
            return
        self._block = None
        try:
            shm.close()
        except BufferError:  # a view still exported: unlink anyway, the mapping goes with us
            pass
        try:
            shm.unlink()
        except FileNotFoundError:
            pass

    @property
    def instability(self) -> str | None:
        """As :attr:`MujocoBackend.instability`, from the newest state read."""
        last = self._last
        if last is None or Fault.EMULATOR_UNSTABLE not in last.faults:
            return None
        return last.fault_detail

    @property
    def shm_name(self) -> str | None:
        """The shared-memory block's name (``/dev/shm/<name>`` on Linux), while connected."""
        return None if self._shm is None else self._shm.name

    # ------------------------------------------------------------------ state

    def _read_state(self) -> RobotState:
        assert self._block is not None
        got = self._block.state.read(tries=_SEQLOCK_TRIES, unless=self._last_seq)
        if got is None:
            return self._stale()
        s, snap = got
        self._last_seq = s
        n = self._n_raw
        state = build_state(self.robot, self.options, self._rng, self._nq, self._nv,
                            snap[1:1 + n], snap[1 + n:], float(snap[0]))
        self._last = state
        return state

    def _stale(self) -> RobotState:
        """The last state again: nothing new was published since the previous read. Within
        a control tick of its stamp it is still the robot's state (reads after a missed
        deadline come < 2 ms apart, and a STALE flag there cost tracker calls: 4 of 4
        process runs of bench_realtime fell or faulted after a command change, the thread
        path 1 of 3); older, it is flagged."""
        last = self._last
        if last is None:
            raise HalError("mujoco process: no state published yet")
        if self._dead is None and not self._proc.is_alive():
            self._dead = self._death()
        age_s = time.monotonic() - last.timestamp_s
        if self._dead is None and age_s <= self.robot.control_dt_s:
            return last
        faults = last.faults | Fault.STALE
        if self._dead is not None or age_s > STALE_AFTER_S:
            faults |= Fault.MISSING_REPLY
        return dataclasses.replace(last, faults=faults)

    def _death(self) -> str:
        code = self._proc.exitcode
        if code is not None and code < 0:
            try:
                return f"the emulator process was killed by {signal.Signals(-code).name}"
            except ValueError:
                pass
        return f"the emulator process exited (exit code {code})"

    # ------------------------------------------------------------------ commands

    def _write_command(self, command: JointCommand) -> None:
        if self._dead is not None:
            raise HalError(f"mujoco process: {self._dead}; the command was not sent")
        assert self._block is not None
        self._block.command.write(*[getattr(command, field) for field in CMD_FIELDS])
        self.last_command = command
        self.commands_sent += 1

    # ------------------------------------------------------------------ rare operations

    def push(self, body_name: str, force_n: Sequence[float], duration_s: float) -> None:
        """As :meth:`MujocoBackend.push`; checked here, sent without waiting (it comes from
        a tick)."""
        self._require_connected("push")
        force = checked_push(force_n, duration_s)
        if body_name not in self.bodies:
            raise HalError(f"mujoco: no body {body_name!r}; valid: {', '.join(self.bodies)}")
        self._send("push", (body_name, force.tolist(), float(duration_s)))

    def reset(self, q_rad: Sequence[float] | np.ndarray | None = None,
              root_pos_m: Sequence[float] | np.ndarray | None = None,
              root_quat_wxyz: Sequence[float] | np.ndarray | None = None,
              qvel: Sequence[float] | np.ndarray | None = None) -> None:
        """As :meth:`MujocoBackend.reset`, in the child."""
        self._call("reset", {"q_rad": q_rad, "root_pos_m": root_pos_m,
                             "root_quat_wxyz": root_quat_wxyz, "qvel": qvel})

    def set_elastic_band(self, band: ElasticBand | None) -> None:
        """As :meth:`MujocoBackend.set_elastic_band`, in the child."""
        self._call("band", band)

    def realtime_stats(self) -> RealtimeStats:
        """The child's physics pacing so far (real-time factor and step lateness)."""
        result: RealtimeStats = self._call("stats")
        return result

    def render_frame(self, width: int = 320, height: int = 240,
                     markers: Sequence[np.ndarray] = ()) -> np.ndarray:
        """As :meth:`MujocoBackend.render_frame`, rendered in the child (a pipe round trip
        of the frame: ~0.2 MB at 320×240)."""
        frame: np.ndarray = self._call("render", width, height,
                                       [np.asarray(m, dtype=np.float64) for m in markers])
        return frame

    def _send(self, op: str, args: tuple[Any, ...]) -> None:
        if self._conn is None or self._dead is not None:
            raise HalError(f"mujoco process: {op}: {self._dead or 'not connected'}")
        try:
            with self._rpc:
                self._conn.send((op, args))
        except (OSError, ValueError) as exc:
            raise HalError(f"mujoco process: {op}: the emulator process is gone ({exc})") from exc

    def _call(self, op: str, *args: Any) -> Any:
        """``op`` in the child and its answer; a :class:`HalError` after
        :data:`RPC_TIMEOUT_S`, or as soon as the child counts as frozen (:meth:`frozen_s`:
        it cannot answer, so nobody waits longer for it)."""
        self._require_connected(op)
        if self._conn is None or self._dead is not None:
            raise HalError(f"mujoco process: {op}: {self._dead or 'not connected'}")
        if (frozen := self.frozen_s()) is not None:
            raise HalError(f"mujoco process: {op}: {self._frozen_message(frozen)}")
        with self._rpc:
            try:
                self._conn.send((op, args))
                self._wait_answer(time.monotonic() + RPC_TIMEOUT_S, check_frozen=True)
                tag, payload = self._conn.recv()
            except HalError as exc:
                raise HalError(f"mujoco process: {op}: {exc}") from None
            except (OSError, EOFError, ValueError) as exc:
                raise HalError(f"mujoco process: {op}: the emulator process is gone "
                               f"({exc!r})") from exc
        if tag == "error":
            raise payload
        return payload

    def _wait_answer(self, deadline: float, *, check_frozen: bool) -> None:
        """Until the child's answer is on the pipe: a :class:`HalError` at ``deadline``, or
        (``check_frozen``) once the child is frozen; polled in slices of 50 ms."""
        assert self._conn is not None
        while not self._conn.poll(min(0.05, max(0.0, deadline - time.monotonic()))):
            if check_frozen and (frozen := self.frozen_s()) is not None:
                raise HalError(self._frozen_message(frozen))
            if time.monotonic() >= deadline:
                raise HalError(f"no answer in {RPC_TIMEOUT_S} s")

    def frozen_s(self) -> float | None:
        """How long the child has published nothing, once it counts as frozen, else
        ``None``: past :data:`FROZEN_AFTER_S` while the process is stopped (SIGSTOP, a
        debugger), or past :data:`HUNG_AFTER_S` in any state. A live child publishes every
        physics step (2 ms), also while it answers a pipe operation."""
        block = self._block
        if not self._live or block is None:
            return None  # physics not started yet (or the block is released)
        age_s = time.monotonic() - float(block.state.data[0])  # the newest sample's stamp
        if age_s > HUNG_AFTER_S or (age_s > FROZEN_AFTER_S and self._stopped()):
            return age_s
        return None

    def _stopped(self) -> bool:
        """Whether the child process is in the stopped state (Linux ``/proc``; elsewhere
        never, and only :data:`HUNG_AFTER_S` applies)."""
        try:
            with open(f"/proc/{self.pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] in ("T", "t")
        except (OSError, IndexError):
            return False

    @staticmethod
    def _frozen_message(age_s: float) -> str:
        return (f"the emulator process has published no state for {age_s:.2f} s (stopped: "
                f"limit {FROZEN_AFTER_S} s; hung: {HUNG_AFTER_S} s)")

    def _expect(self, tag: str, timeout_s: float) -> Any:
        """The child's next start-up message, which must be ``tag``."""
        assert self._conn is not None
        t_end = time.monotonic() + timeout_s
        while not self._conn.poll(0.1):
            if not self._proc.is_alive():
                raise HalError(f"mujoco process: {self._death()} while starting")
            if time.monotonic() > t_end:
                raise HalError(f"mujoco process: no {tag!r} from the emulator process in "
                               f"{timeout_s} s")
        try:
            got, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise HalError(f"mujoco process: the emulator process is gone while starting "
                           f"({exc!r})") from exc
        if got == "error":
            raise payload
        if got != tag:
            raise HalError(f"mujoco process: expected {tag!r} from the child, got {got!r}")
        return payload
