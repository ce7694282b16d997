"""The emulator in its own process: real-time ``--hal mujoco`` (``MujocoOptions.process``).

Why: in real time the in-process emulator paces its physics on a thread of the control
loop's process (500 steps/s, each ~0.2 ms of MuJoCo plus Python around it), so physics and
the loop take turns at one GIL. On the 2-core machine of issue 14 that cost 14 deadline misses
in 10 s (tick compute p99 21.9 ms for a 20 ms period). A real robot is outside the loop's
process; so is this emulator now.

The child (``multiprocessing`` *spawn*) runs the unchanged :class:`MujocoBackend` in its
real-time mode, paced by its :class:`~rbfm_sdk.hal.mujoco_realtime.RealtimePacer`; after every
physics step it publishes the backend's raw sample (:meth:`MujocoBackend.sample`: the same
``mj_forward``-fresh ``[step, qpos, qvel, sensordata, kd]`` an in-process read computes) with
its ``time.monotonic()`` stamp and the motor temperatures; before every step it applies the
newest command, if there is one. Both travel through one ``multiprocessing.shared_memory``
block, each region guarded by its own sequence counter (a seqlock: the one writer makes the
counter odd, writes, makes it even; a reader copies and retries if the counter was odd or
moved), so a read never sees a torn array and neither side ever waits for the other. The rare
operations (reset, push, elastic band, real-time statistics, offscreen frames, close) go over
a pipe.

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
  (no allocation).
* A frozen child (stopped by SIGSTOP or a debugger, or hung: :meth:`~MujocoProcessBackend.
  frozen_s`) never holds the caller: the pipe operations give up on it at once, and
  ``close()`` kills it instead of waiting; ``close()`` takes at most :data:`CLOSE_TIMEOUT_S`.
* The child exits when the parent dies (the pipe reaches end-of-file, or its parent pid
  changes) after damping its motors; the parent owns the shared memory and unlinks it on
  every exit path (``close()``, a failed ``connect()``, a dead child); if the parent itself
  is killed, ``multiprocessing``'s resource tracker unlinks it.

Memory order: the seqlock relies on the stores of one side becoming visible in program order
to the other, which x86-64 guarantees (TSO); numpy and CPython put no fence between them, so
on a weakly ordered CPU (aarch64) a torn read is unlikely but not excluded.

Cost: publishing is one ``mj_forward`` per physics step (~0.1 ms here) in the child, which the
loop's process no longer pays at its 50 Hz reads.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.mujoco_backend import (
    ElasticBand,
    MujocoBackend,
    MujocoOptions,
    build_state,
    checked_push,
)
from rbfm_sdk.hal.mujoco_realtime import RealtimePacer, RealtimeStats
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

STALE_AFTER_S = 0.06  # 3 control ticks with no new sample: MISSING_REPLY (30 physics steps)
START_TIMEOUT_S = 60.0  # spawn + import mujoco + build the model; ~1-3 s, more when loaded
RPC_TIMEOUT_S = 10.0  # an answering child replies in ~1 ms (a frame: ~10 ms)
FROZEN_AFTER_S = 0.5  # no sample for this long from a stopped child (SIGSTOP): frozen
HUNG_AFTER_S = 2.0  # no sample for this long whatever its state: hung (a busy child's first
# offscreen frame holds its interpreter lock, and so its physics thread, for ~0.5 s here)
CLOSE_TIMEOUT_S = 2.0  # close(): the child's damping handshake and exit, all told
PARENT_POLL_S = 0.1  # the child checks its parent this often
_SEQLOCK_TRIES = 64  # a write is a ~1 µs copy; past this the writer is stopped or dead
_HEADER = 8  # int64 words: [state seq, command seq, …spare]
_STATE_SEQ, _CMD_SEQ = 0, 1
_CMD_FIELDS = ("q_rad", "dq_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "tau_ff_nm")


def _views(buf: Any, n_state: int, n_joints: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(seq int64 (_HEADER,), state float64 (n_state,), command float64 (5, n_joints)) on
    ``buf``: ``state`` is ``[stamp_s, raw sample…, motor temperature…]``."""
    seq = np.ndarray((_HEADER,), dtype=np.int64, buffer=buf)
    state = np.ndarray((n_state,), dtype=np.float64, buffer=buf, offset=8 * _HEADER)
    cmd = np.ndarray((len(_CMD_FIELDS), n_joints), dtype=np.float64, buffer=buf,
                     offset=8 * (_HEADER + n_state))
    return seq, state, cmd


def _block_size(n_state: int, n_joints: int) -> int:
    return 8 * (_HEADER + n_state + len(_CMD_FIELDS) * n_joints)


# ---------------------------------------------------------------------- the child


class _PublishingBackend(MujocoBackend):
    """The emulator inside the child: its real-time step also takes the newest command
    from shared memory before the step and publishes the state after it."""

    _seq: np.ndarray | None = None  # the views on the block, while attached

    def attach(self, buf: Any, n_state: int) -> None:
        with self.lock:
            self._seq, self._state_out, self._cmd_in = _views(buf, n_state, self.robot.n_joints)
            self._cmd_copy = np.empty_like(self._cmd_in)
            self._cmd_seen = 0
            self._n_raw = n_state - 1 - self.robot.n_joints

    def detach(self) -> None:
        """Drop the views (under the lock the physics step holds while it uses them), so the
        block can be closed."""
        with self.lock:
            self._seq = self._state_out = self._cmd_in = None  # type: ignore[assignment]

    def start_realtime(self) -> None:
        """Start living: physics paced to the wall clock from now (built in lockstep, so
        that nothing moved while the loop's side was still setting up)."""
        self.lockstep = False
        self._pacer = RealtimePacer(self._realtime_step, self.options.timestep_s)
        self._pacer.start()

    def _realtime_step(self) -> None:
        with self.lock:
            if self._seq is not None:
                self._take_command()
            self._run_steps(1)
            if self._seq is not None:
                self._publish()
        self._sync_viewer()

    def _take_command(self) -> None:
        seq = self._seq
        assert seq is not None
        s = int(seq[_CMD_SEQ])
        if s == self._cmd_seen or s & 1:
            return  # nothing new, or the loop is writing it: next step
        np.copyto(self._cmd_copy, self._cmd_in)
        if int(seq[_CMD_SEQ]) != s:
            return
        self._cmd_seen = s
        c = self._cmd_copy.copy()  # the command keeps its arrays (command latency queues it)
        self.write_command(JointCommand(q_rad=c[0], dq_rad_s=c[1], kp_nm_per_rad=c[2],
                                        kd_nm_s_per_rad=c[3], tau_ff_nm=c[4]))

    def _publish(self) -> None:
        raw = self.sample()
        seq, out, n = self._seq, self._state_out, self._n_raw
        assert seq is not None
        seq[_STATE_SEQ] += 1  # odd: writing
        out[0] = time.monotonic()
        out[1:1 + n] = raw
        out[1 + n:] = self.motor_temp_c
        seq[_STATE_SEQ] += 1  # even: complete


def _child_main(conn: Connection, robot: RobotConfig, options: MujocoOptions,
                parent_pid: int) -> None:
    """Entry point of the emulator process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the loop's: it stops, then damps
    shm: shared_memory.SharedMemory | None = None
    backend: _PublishingBackend | None = None
    try:
        backend = _PublishingBackend(robot, dataclasses.replace(options, lockstep=True))
        backend.connect()  # the model, at rest: physics starts on "go"
        nq, nv = backend.model.nq, backend.model.nv
        n_state = 1 + len(backend.sample()) + robot.n_joints
        bodies = [backend.model.body(i).name for i in range(1, backend.model.nbody)]
        conn.send(("dims", {"n_state": n_state, "nq": nq, "nv": nv, "bodies": bodies}))
        tag, name = conn.recv()
        if tag != "attach":
            return  # the parent gave up while this process was starting
        shm = _attach(name)
        backend.attach(shm.buf, n_state)
        conn.send(("ready", {"pid": os.getpid()}))
        if conn.recv()[0] != "go":
            return
        backend.start_realtime()  # physics lives from here (motors in damping), as a robot
        _serve(conn, backend, parent_pid)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass  # the parent is gone
    except BaseException as exc:
        try:
            conn.send(("error", _picklable(exc)))
        except (OSError, ValueError):
            pass
        traceback.print_exc(file=sys.stderr)
        raise SystemExit(3) from None
    finally:
        if backend is not None:
            backend.detach()
            backend.close()  # the last thing the motors get is damping
        if shm is not None:
            shm.close()  # the parent unlinks


def _attach(name: str) -> shared_memory.SharedMemory:
    # Python < 3.13 registers an attached block with the resource tracker too; spawned
    # children share the parent's tracker, whose registry is a set: no double unlink.
    return shared_memory.SharedMemory(name=name)


def _serve(conn: Connection, backend: _PublishingBackend, parent_pid: int) -> None:
    """Answer the rare operations until ``close``, the parent's death or a physics error."""
    pacer = backend._pacer
    while True:
        if pacer is not None and pacer.error is not None:
            raise HalError(f"mujoco process: the physics thread died: {pacer.error!r}")
        if os.getppid() != parent_pid:
            return  # orphaned (the pipe normally tells first)
        if not conn.poll(PARENT_POLL_S):
            continue
        op, args = conn.recv()
        if op == "close":
            backend.detach()
            backend.close()
            conn.send(("ok", None))
            return
        if op == "push":  # no reply: it comes from a tick and was checked in the parent
            try:
                backend.push(*args)
            except Exception:
                traceback.print_exc(file=sys.stderr)
            continue
        try:
            if op == "reset":
                result: Any = backend.reset(**args[0])
            elif op == "band":
                result = backend.set_elastic_band(args[0])
            elif op == "stats":
                result = backend.realtime_stats()
            elif op == "render":
                result = backend.render_frame(*args)
            else:
                raise HalError(f"mujoco process: unknown operation {op!r}")
        except Exception as exc:
            conn.send(("error", _picklable(exc)))
        else:
            conn.send(("ok", result))


def _picklable(exc: BaseException) -> BaseException:
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return HalError(f"mujoco process: {type(exc).__name__}: {exc}")


# ---------------------------------------------------------------------- the loop's side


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
        proc = ctx.Process(target=_child_main, name="rbfm-emulator", daemon=True,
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
        self._shm = shared_memory.SharedMemory(create=True, size=_block_size(n_state, n))
        self._seq, self._state_in, self._cmd_out = _views(self._shm.buf, n_state, n)
        self._seq[:] = 0
        self._n_raw = n_state - 1 - n
        parent.send(("attach", self._shm.name))
        self.pid = int(self._expect("ready", START_TIMEOUT_S)["pid"])

    def _connect(self) -> None:
        self.prepare()
        assert self._conn is not None
        self._conn.send(("go", ()))
        t_end = time.monotonic() + START_TIMEOUT_S
        while int(self._seq[_STATE_SEQ]) < 2:  # the first published sample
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
        self._seq = self._state_in = self._cmd_out = None  # type: ignore[assignment]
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
        seq, src = self._seq, self._state_in
        snap = None
        for _ in range(_SEQLOCK_TRIES):
            s = int(seq[_STATE_SEQ])
            if s & 1:
                continue
            snap = src.copy()  # the one copy out of shared memory
            if int(seq[_STATE_SEQ]) == s:
                break
            snap = None
        if snap is None or s == self._last_seq:
            return self._stale()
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
        seq, out = self._seq, self._cmd_out
        seq[_CMD_SEQ] += 1  # odd: writing
        for i, field in enumerate(_CMD_FIELDS):
            out[i] = getattr(command, field)
        seq[_CMD_SEQ] += 1  # even: complete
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
        if not self._live or self._state_in is None:
            return None  # physics not started yet (or the block is released)
        age_s = time.monotonic() - float(self._state_in[0])  # the newest sample's stamp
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
