"""Where a real-time run's processes and threads run: CPU affinity, SCHED_FIFO, and the
idle spinner that keeps the loop's CPU from halting between ticks (Linux; every call says
what it got, or why not, instead of raising). The runtime decides what goes where
(:meth:`~rbfm_sdk.runtime.runner.Runtime.run`); these are the means."""

from __future__ import annotations

import os
import sys

#: the spinner's whole program: on the given CPU at SCHED_IDLE, spin while its parent lives
_SPIN = ("import os, sys\n"
         "parent = int(sys.argv[2])\n"
         "os.sched_setaffinity(0, {int(sys.argv[1])})\n"
         "os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\n"
         "while os.getppid() == parent:\n"
         "    pass\n")


def spawn_spinner(cpus: object) -> int | None:
    """A process that keeps the loop's CPU (``cpus``: the one it is pinned to) busy between
    ticks at SCHED_IDLE, below every other task: any thread that wants the CPU preempts it
    at once, and the CPU never halts. On this project's 2-core virtual machine a tick that
    follows a halted CPU runs slower than one that follows a busy CPU (the loop was faster
    beside a training run than quiet). ``python benchmarks/bench_realtime.py --duration 60
    --only process --pin on --idle both --repeat 2``, quiet: tick compute p50 2.32 / 2.64 ms
    with the spinner against 2.44 / 3.42 ms without, tracker p99 1.84 / 2.13 against 1.88 /
    2.33 ms. Beside a training run the trainer kept its rate (2.95 optimiser steps/s; 0.80
    when instead the loop's thread polled its CPU under SCHED_FIFO, which no normal task
    preempts).
    It is spawned under normal scheduling and drops itself to SCHED_IDLE (a child of the
    loop's SCHED_FIFO thread would otherwise start its interpreter at the loop's priority, on
    its CPU; ``posix_spawn`` refuses SCHED_IDLE itself), ends with the run, or by itself
    when its parent is gone. Returns its pid; ``None`` (the CPU halts between ticks,
    as before) where it cannot start."""
    if not (isinstance(cpus, list) and len(cpus) == 1 and hasattr(os, "posix_spawn")
            and hasattr(os, "SCHED_IDLE")):
        return None
    try:
        return os.posix_spawn(sys.executable, [sys.executable, "-S", "-c", _SPIN,
                                               str(cpus[0]), str(os.getpid())], os.environ,
                              scheduler=(os.SCHED_OTHER, os.sched_param(0)),
                              file_actions=[(os.POSIX_SPAWN_OPEN, fd, os.devnull, os.O_RDWR, 0)
                                            for fd in (0, 1, 2)])
    except OSError:
        return None


def set_affinity(pid: int, cpus: set[int], *, all_threads: bool = False) -> list[int] | str:
    """``sched_setaffinity`` of ``pid`` (0: the calling thread), with ``all_threads`` of
    every thread of that process (Linux sets one thread's; ``/proc/PID/task`` lists them).
    Returns the CPUs set, or why not."""
    tids = (threads_of(pid) or [pid]) if all_threads else [pid]
    try:
        for tid in tids:
            os.sched_setaffinity(tid, cpus)
    except (OSError, AttributeError) as exc:
        return f"refused: {exc}"
    return sorted(cpus)


def threads_of(pid: int) -> list[int]:
    """The thread ids of process ``pid`` (Linux ``/proc/PID/task``; ``[]`` where
    unreadable)."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def children_of(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux ``/proc/PID/task/TID/children``; ``[]`` where
    unreadable)."""
    found: list[int] = []
    try:
        for tid in threads_of(pid):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                found += [int(c) for c in f.read().split()]
    except (OSError, ValueError):
        pass
    return found


def set_fifo(priority: int, pid: int = 0, *, all_threads: bool = False) -> str:
    """Real-time scheduling for thread ``pid`` (0: the calling thread, the loop's), as the
    paper isolates its controller process; with ``all_threads`` every thread of process
    ``pid``. The runtime gives the loop's thread, and the other threads of its process,
    their old scheduling back when the loop ends (the child processes end with the run)."""
    tids = (threads_of(pid) or [pid]) if all_threads else [pid]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"refused: {exc}"
    return f"SCHED_FIFO {priority}"
