"""The emulator process itself (the child of
:class:`~rbfm_sdk.hal.mujoco_process.MujocoProcessBackend`): the unchanged
:class:`MujocoBackend` in real time, publishing its state into shared memory after every
physics step and taking the newest command before it (:mod:`~rbfm_sdk.hal.mujoco_shm`), and
answering the rare operations that come over the pipe (:data:`OPERATIONS`).

Start-up handshake over the pipe: the child sends ``dims`` (sizes, body names), gets
``attach`` (the block's name), sends ``ready`` (its pid), gets ``go`` and starts living.
It exits on ``close``, when the parent dies (the pipe reaches end-of-file, or its parent pid
changes) or when its physics thread dies, damping its motors on every way out.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import signal
import sys
import time
import traceback
from collections.abc import Callable
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import HalError
from rbfm_sdk.hal.mujoco_backend import MujocoBackend, MujocoOptions
from rbfm_sdk.hal.mujoco_realtime import RealtimePacer
from rbfm_sdk.hal.mujoco_shm import CMD_FIELDS, EmulatorBlock
from rbfm_sdk.hal.types import JointCommand

PARENT_POLL_S = 0.1  # the child checks its parent this often


class PublishingBackend(MujocoBackend):
    """The emulator inside the child: its real-time step also takes the newest command
    from shared memory before the step and publishes the state after it."""

    _block: EmulatorBlock | None = None  # the views on the shared block, while attached

    def attach(self, buf: Any, n_state: int) -> None:
        with self.lock:
            self._block = EmulatorBlock(buf, n_state, self.robot.n_joints)
            self._cmd_seen = 0

    def detach(self) -> None:
        """Drop the views (under the lock the physics step holds while it uses them), so the
        block can be closed."""
        with self.lock:
            self._block = None

    def start_realtime(self) -> None:
        """Start living: physics paced to the wall clock from now (built in lockstep, so
        that nothing moved while the loop's side was still setting up)."""
        self.lockstep = False
        self._pacer = RealtimePacer(self._realtime_step, self.options.timestep_s)
        self._pacer.start()

    def _realtime_step(self) -> None:
        with self.lock:
            if self._block is not None:
                self._take_command(self._block)
            self._run_steps(1)
            if self._block is not None:
                raw = self.sample()
                self._block.state.write(time.monotonic(), raw, self.motor_temp_c)
        self._sync_viewer()

    def _take_command(self, block: EmulatorBlock) -> None:
        got = block.command.read(tries=1, unless=self._cmd_seen)
        if got is None:
            return  # nothing new, or the loop is writing it: next step
        self._cmd_seen, flat = got
        c = flat.reshape(len(CMD_FIELDS), -1)  # a new array: command latency may queue it
        self.write_command(JointCommand(q_rad=c[0], dq_rad_s=c[1], kp_nm_per_rad=c[2],
                                        kd_nm_s_per_rad=c[3], tau_ff_nm=c[4]))


# the pipe's operations with an answer: name -> what the child does with the arguments
OPERATIONS: dict[str, Callable[[PublishingBackend, Any], Any]] = {
    "reset": lambda backend, args: backend.reset(**args[0]),
    "band": lambda backend, args: backend.set_elastic_band(args[0]),
    "stats": lambda backend, args: backend.realtime_stats(),
    "render": lambda backend, args: backend.render_frame(*args),
}
# … and those without (a push comes from a tick and was checked in the parent)
UNANSWERED: dict[str, Callable[[PublishingBackend, Any], Any]] = {
    "push": lambda backend, args: backend.push(*args),
}


def child_main(conn: Connection, robot: RobotConfig, options: MujocoOptions,
               parent_pid: int) -> None:
    """Entry point of the emulator process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the loop's: it stops, then damps
    shm: shared_memory.SharedMemory | None = None
    backend: PublishingBackend | None = None
    try:
        backend = PublishingBackend(robot, dataclasses.replace(options, lockstep=True))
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


def _serve(conn: Connection, backend: PublishingBackend, parent_pid: int) -> None:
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
        if op in UNANSWERED:
            try:
                UNANSWERED[op](backend, args)
            except Exception:
                traceback.print_exc(file=sys.stderr)
            continue
        try:
            handler = OPERATIONS.get(op)
            if handler is None:
                raise HalError(f"mujoco process: unknown operation {op!r}")
            result = handler(backend, args)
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
