"""The emulator in its own process (real-time ``--hal mujoco``): real MuJoCo physics in a
real spawned child, real shared memory, the real closed loop with the fixture models."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.hal import Fault, JointCommand, create_backend
from rbfm_sdk.hal.mujoco_backend import MujocoBackend, MujocoOptions
from rbfm_sdk.hal.mujoco_process import (
    CLOSE_TIMEOUT_S,
    FROZEN_AFTER_S,
    STALE_AFTER_S,
    MujocoProcessBackend,
)
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from tests.fixtures.models import write_fixture_models
from tests.hal_contract import HalContract

SHM = Path("/dev/shm")
ROOT = Path(__file__).resolve().parents[1]


class TestMujocoProcessContract(HalContract):
    def make_backend(self, robot):
        return create_backend("mujoco", robot, lockstep=False)


@pytest.fixture
def sim(robot):
    backend = create_backend("mujoco", robot, lockstep=False)
    with backend:
        yield backend


def _wait_for(predicate, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (dead, not yet reaped) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_real_time_mujoco_is_the_emulator_process_unless_asked(robot):
    assert isinstance(create_backend("mujoco", robot, lockstep=False), MujocoProcessBackend)
    assert type(create_backend("mujoco", robot, lockstep=False, process=False)) is MujocoBackend
    assert type(create_backend("mujoco", robot)) is MujocoBackend  # lockstep stays in-process


def test_bad_options_name_the_field(robot):
    with pytest.raises(ConfigError, match=r"mujoco\.process = 'yes': must be True or False"):
        create_backend("mujoco", robot, lockstep=False, process="yes")
    with pytest.raises(ConfigError, match=r"mujoco\.lockstep = 1: must be True or False"):
        create_backend("mujoco", robot, lockstep=1)
    with pytest.raises(ConfigError, match=r"mujoco\.lockstep = True: the emulator process "
                                          r"runs in real time"):
        MujocoProcessBackend(robot, MujocoOptions(lockstep=True))
    with pytest.raises(ConfigError, match=r"RunConfig\.pin_cpus = 'no': must be True or False"):
        RunConfig(pin_cpus="no")


def test_state_arrives_and_advances_in_real_time(sim):
    assert sim.pid != os.getpid() and _pid_alive(sim.pid)
    s0 = sim.read_state()
    time.sleep(0.3)
    s1 = sim.read_state()
    age_s = time.monotonic() - s1.timestamp_s
    again = sim.read_state()  # the same sample or the next: a read never goes back or stalls
    stats = sim.realtime_stats()
    assert s0.faults == Fault.NONE and s1.faults == Fault.NONE and s1.finite
    assert 0.25 < s1.timestamp_s - s0.timestamp_s < 0.45  # stamped by the child, monotonic
    assert age_s < STALE_AFTER_S
    assert s1.root is not None and s1.root.ground_truth
    # (the child publishes every 2 ms: "nothing in between" failed once in a fresh-clone CI
    # run, the second read 2.1 ms after the first)
    assert 0.0 <= again.timestamp_s - s1.timestamp_s < 0.05 and again.faults == Fault.NONE
    assert stats.steps > 100 and 0.5 < stats.factor < 1.1  # paced, not run flat out


def test_a_command_written_here_moves_a_joint_in_the_child(sim, robot):
    j = robot.joint_names.index("left_shoulder_pitch_joint")
    q = robot.default_q.copy()
    q0 = float(sim.read_state().q_rad[j])
    q[j] = q0 - 0.6
    cmd = JointCommand.position(robot, q)
    for _ in range(30):  # 0.6 s at 50 Hz
        sim.write_command(cmd)
        time.sleep(0.02)
    moved = q0 - float(sim.read_state().q_rad[j])
    assert moved > 0.4, moved
    assert sim.commands_sent == 30 and sim.last_command is cmd


def test_reset_and_push_reach_the_child(sim, robot):
    q = robot.default_q.copy()
    q[robot.joint_names.index("right_elbow_joint")] = 1.2
    sim.write_command(JointCommand.position(robot, q))
    sim.reset(q_rad=q, root_pos_m=[0.3, 0.0, 1.2])  # in the air: nothing but the push moves x
    time.sleep(0.05)
    s = sim.read_state()
    np.testing.assert_allclose(s.q_rad, q, atol=0.05)
    x0 = float(s.root.pos_m[0])
    assert abs(x0 - 0.3) < 0.01
    sim.push("pelvis", (400.0, 0.0, 0.0), 0.1)
    time.sleep(0.25)
    assert float(sim.read_state().root.pos_m[0]) - x0 > 0.05
    with pytest.raises(HalError, match=r"no body 'torso'.*torso_link"):
        sim.push("torso", (1.0, 0.0, 0.0), 0.1)
    bad = q.copy()
    bad[20] = 2.0  # errors raised in the child come back with their message
    with pytest.raises(ConfigError, match=r"reset\.q_rad\[20\] \(left_wrist_pitch_joint\)"):
        sim.reset(q_rad=bad)


def _stopped(pid: int) -> bool:
    """Every thread of ``pid`` in the stopped state (SIGSTOP reaches them one by one)."""
    tasks = os.listdir(f"/proc/{pid}/task")
    states = []
    for t in tasks:
        with open(f"/proc/{pid}/task/{t}/stat") as f:
            states.append(f.read().rsplit(")", 1)[1].split()[0])
    return all(st == "T" for st in states)


def test_offscreen_frames_and_the_elastic_band_go_through_the_pipe(sim):
    from rbfm_sdk.hal.mujoco_backend import ElasticBand

    frame = sim.render_frame(width=160, height=120, markers=[np.array([0.3, 0.0, 0.95])])
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 5
    sim.set_elastic_band(ElasticBand())
    sim.set_elastic_band(None)


def test_a_stalled_child_is_flagged_stale_then_missing_and_reads_never_block(sim):
    sim.read_state()
    os.kill(sim.pid, signal.SIGSTOP)
    try:
        assert _wait_for(lambda: _stopped(sim.pid), 2.0)
        sim.read_state()  # the last sample published before the stop
        t0 = time.perf_counter()
        first = sim.read_state()
        first_s = time.perf_counter() - t0
        time.sleep(STALE_AFTER_S + 0.01)
        later = sim.read_state()
    finally:
        os.kill(sim.pid, signal.SIGCONT)
    assert first.faults in (Fault.NONE, Fault.STALE)  # STALE once older than a tick
    assert later.faults == Fault.STALE | Fault.MISSING_REPLY  # old: it damps past its limit
    assert later.timestamp_s == first.timestamp_s
    assert first_s < 0.01  # a read never waits for the child
    assert _wait_for(lambda: sim.read_state().faults == Fault.NONE, 2.0)  # and it recovers


def test_a_killed_child_is_a_fault_and_its_shared_memory_goes(robot):
    backend = create_backend("mujoco", robot, lockstep=False)
    with backend:
        name = backend.shm_name
        assert (SHM / name).exists()
        backend.read_state()
        os.kill(backend.pid, signal.SIGKILL)
        t0 = time.monotonic()
        assert _wait_for(lambda: Fault.MISSING_REPLY in backend.read_state().faults, 0.5)
        assert time.monotonic() - t0 < 0.5
        with pytest.raises(HalError, match="killed by SIGKILL"):
            backend.write_command(JointCommand.position(robot, robot.default_q))
    assert not (SHM / name).exists()


def test_a_child_that_fails_to_start_says_why_and_leaves_nothing(robot):
    from rbfm_sdk.hal.mujoco_backend import ElasticBand

    backend = create_backend("mujoco", robot, lockstep=False,
                             elastic_band=ElasticBand(body="nope"))
    with pytest.raises(HalError, match=r"no body 'nope'; valid: .*torso_link"):
        backend.connect()  # raised in the child, re-raised here
    assert backend.shm_name is None and not backend.connected
    assert backend._proc is not None and not backend._proc.is_alive()
    backend.close()


def test_close_unlinks_the_shared_memory_and_ends_the_child(robot):
    backend = create_backend("mujoco", robot, lockstep=False)
    backend.connect()
    name, pid = backend.shm_name, backend.pid
    assert (SHM / name).exists()
    backend.close()
    assert not (SHM / name).exists()
    assert _wait_for(lambda: not _pid_alive(pid), 2.0)


def test_the_child_exits_and_the_memory_goes_when_the_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from rbfm_sdk.config import load_robot_config
        from rbfm_sdk.hal import create_backend
        if __name__ == "__main__":
            b = create_backend("mujoco", load_robot_config(), lockstep=False)
            b.connect()
            print(b.pid, b.shm_name, flush=True)
            time.sleep(60)
    """))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    try:
        assert parent.stdout is not None
        pid_s, name = parent.stdout.readline().split()
        child = int(pid_s)
        assert _pid_alive(child) and (SHM / name).exists()
        parent.kill()
        parent.wait(timeout=5)
        assert _wait_for(lambda: not _pid_alive(child), 3.0)
        assert _wait_for(lambda: not (SHM / name).exists(), 5.0)  # the resource tracker's
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=5)
        if parent.stdout is not None:
            parent.stdout.close()


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("fixture_models"), robot)


def test_a_real_time_closed_loop_runs_on_the_emulator_process(robot, models):
    """Also the placement: the loop's thread apart from the emulator, and the process's
    other threads (here one started before the run, as the command server and the
    recorder are) with the emulator while it runs, off the loop's CPU, and both given their
    CPUs back afterwards."""
    cfg = RunConfig(hal="mujoco", lockstep=False, worker="thread", duration_s=2.0,
                    text="wave right hand")
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, daemon=True)
    helper.start()
    before = os.sched_getaffinity(helper.native_id)
    seen: list[set[int]] = []
    try:
        with Runtime(cfg, models, robot=robot) as rt:
            spinner: list[tuple[int, set[int]]] = []

            def on_tick(k: int) -> None:
                seen.append(os.sched_getaffinity(helper.native_id))
                pid = rt.placement.get("idle_spinner")
                if k == 60 and pid is not None:  # started 1.2 s before: set up by now
                    spinner.append((os.sched_getscheduler(pid), os.sched_getaffinity(pid)))

            rt.loop.on_tick = on_tick
            s = rt.run()
            name = rt.backend.shm_name
        after = os.sched_getaffinity(helper.native_id)
    finally:
        stop.set()
    assert s["emulator"] == "process" and s["final_mode"] == "DAMPING"
    assert s["falls"] == 0 and s["replans"] >= 1
    assert s["emulator_realtime"]["steps"] > 500
    p = s["placement"]
    if len(os.sched_getaffinity(0)) >= 2:
        assert p["pinned"] and not set(p["loop"]) & set(p["emulator"])
        assert os.sched_getaffinity(0) == set(p["cpus"])  # the loop's thread is given back
        assert seen and all(cpus == set(p["emulator"]) for cpus in seen)
        assert p["loop_process_threads"][helper.native_id] == p["emulator"]
        assert after == before
        # the loop has its CPU to itself: a spinner keeps it busy, below every other task,
        # and is gone after the run
        assert spinner == [(os.SCHED_IDLE, set(p["loop"]))]
        assert not Path(f"/proc/{p['idle_spinner']}").exists()
        assert s["lateness_ms"]["p99"] < 5.0
    assert not (SHM / name).exists()


def test_an_unpinned_loop_runs_no_spinner(robot, models):
    """The spinner is for a CPU that is the loop's alone: unpinned, there is none."""
    cfg = RunConfig(hal="mujoco", lockstep=False, worker="thread", duration_s=0.5,
                    text="wave right hand", pin_cpus=False)
    with Runtime(cfg, models, robot=robot) as rt:
        s = rt.run()
    assert not s["placement"]["pinned"] and "idle_spinner" not in s["placement"]
    assert s["ticks"] >= 20


def test_the_spinner_ends_with_its_parent():
    """A loop process killed outright (SIGKILL: no finally) leaves no spinner behind."""
    from rbfm_sdk.runtime.placement import spawn_spinner as _spinner

    code = ("import os, sys, time\n"
            "sys.path.insert(0, sys.argv[1])\n"
            "from rbfm_sdk.runtime.placement import spawn_spinner as _spinner\n"
            "print(_spinner([os.sched_getaffinity(0).pop()]), flush=True)\n"
            "time.sleep(60)\n")
    root = str(Path(__file__).resolve().parents[1])
    parent = subprocess.Popen([sys.executable, "-c", code, root], stdout=subprocess.PIPE,
                              text=True)
    try:
        pid = int(parent.stdout.readline())
        time.sleep(0.3)
        assert Path(f"/proc/{pid}").exists()
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()

    def spinning() -> bool:  # (an exited orphan may linger as a zombie until reaped)
        try:
            return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.monotonic() + 5.0
    while spinning() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not spinning()
    assert _spinner("refused") is None  # not pinned to one CPU: none


def test_rt_priority_runs_the_loop_at_sched_fifo_and_gives_the_thread_back(robot, models):
    """``rt_priority``: the loop's ticks run at SCHED_FIFO where the OS permits it (root
    here), and the thread has its old scheduling back afterwards: the run's write-out and a
    next run in the same process (``bench_realtime`` runs several) are not real time."""
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    cfg = RunConfig(hal="mujoco", lockstep=False, worker="thread", duration_s=1.0,
                    text="wave right hand", rt_priority=10)
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, daemon=True)  # as the command server
    helper.start()
    try:
        with Runtime(cfg, models, robot=robot) as rt:
            seen, helper_seen = [], []
            rt.loop.on_tick = lambda k: (seen.append(os.sched_getscheduler(0)),
                                         helper_seen.append(os.sched_getscheduler(
                                             helper.native_id)))
            s = rt.run()
            said = rt.recorder.meta["rt_priority"]  # also in summary.json's "meta"
        helper_after = os.sched_getscheduler(helper.native_id)
    finally:
        stop.set()
    assert s["final_mode"] == "DAMPING" and seen
    if said == "SCHED_FIFO 10":
        assert set(seen) == {os.SCHED_FIFO}
        # the emulator's threads below the loop, the loop process's other threads below
        # them (a thread worker: no planner process)
        assert s["scheduling"] == {"loop": "SCHED_FIFO 10", "emulator": "SCHED_FIFO 5",
                                   "loop_process_threads": "SCHED_FIFO 2"}
        assert set(helper_seen) == {os.SCHED_FIFO}
    else:  # not permitted: said so, and nothing changed
        assert said.startswith("refused") and set(seen) == {before[0]}
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    assert helper_after == before[0]


def test_real_time_runs_ask_for_sched_fifo_by_default_and_refuse_a_bad_priority():
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.clock import DEFAULT_RT_PRIORITY

    assert RunConfig().rt_priority == DEFAULT_RT_PRIORITY
    assert RunConfig(rt_priority=None).rt_priority is None  # normal scheduling
    for bad in (0, 100, 1.5, "50"):
        with pytest.raises(ConfigError, match=r"rt_priority = .*\[1, 99\]"):
            RunConfig(rt_priority=bad)


def test_killing_the_emulator_mid_run_ends_the_loop_in_damping(robot, models):
    cfg = RunConfig(hal="mujoco", lockstep=False, worker="thread", duration_s=4.0,
                    text="wave right hand")
    with Runtime(cfg, models, robot=robot) as rt:
        pid = rt.backend.pid
        rt.loop.at(1.0, lambda: os.kill(pid, signal.SIGKILL))
        t0 = time.monotonic()
        s = rt.run()
        wall = time.monotonic() - t0
        name = rt.backend.shm_name
    faults = [e for e in rt.recorder.events if e["kind"] == "fault"]
    assert s["final_mode"] == "DAMPING" and faults
    # the kill is named (on a machine loaded past its cores a stale-state fault may come
    # first: seen twice at load 6.6; either way the loop damps)
    killed = [f for f in faults if "killed by SIGKILL" in f["detail"]]
    assert killed, [f["detail"] for f in faults]
    assert (killed[0]["tick"] - rt.recorder.arrays()["tick"][0]) * robot.control_dt_s < 1.5
    assert wall < 3.0  # ended early: no 4 s run, no hang on the dead child
    assert not (SHM / name).exists()


@pytest.mark.parametrize("process", [True, False])
def test_both_real_time_paths_pace_physics_to_the_wall_clock(robot, process):
    backend = create_backend("mujoco", robot, lockstep=False, process=process)
    assert isinstance(backend, MujocoProcessBackend) is process
    with backend:
        backend.write_command(JointCommand.position(robot, robot.default_q))
        t0 = backend.read_state().timestamp_s
        time.sleep(0.2)
        t1 = backend.read_state().timestamp_s
        stats = backend.realtime_stats()
    assert 0.15 < t1 - t0 < 0.35 and stats.steps > 50


def test_the_planner_placement_finds_a_process_children():
    """_place_cpus pins the planner's children with it (its text encoder's process, which
    otherwise ran on the loop's core while loading: lateness p99 0.03 -> 0.67 / 2.8 ms):
    the children of a process are read from /proc."""
    import subprocess
    import sys

    from rbfm_sdk.runtime.placement import children_of as _children

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert child.pid in _children(os.getpid())
        assert _children(2 ** 22 + 7) == []  # no such process: none, no error
    finally:
        child.kill()
        child.wait()


def test_a_frozen_child_is_refused_at_once_and_close_does_not_wait_for_it(robot):
    """SIGSTOP (a hung emulator): the pipe operations fail as soon as the child is seen
    frozen instead of after RPC_TIMEOUT_S (10 s), and close() kills it (at main: a 5 s
    handshake poll plus a 5 s join)."""
    backend = create_backend("mujoco", robot, lockstep=False)
    backend.connect()
    name, pid = backend.shm_name, backend.pid
    assert backend.frozen_s() is None and backend.realtime_stats().steps > 0
    os.kill(pid, signal.SIGSTOP)
    try:
        assert _wait_for(lambda: _stopped(pid), 2.0)
        t0 = time.monotonic()
        with pytest.raises(HalError, match=r"stats: the emulator process has published no "
                                           r"state for .* s \(stopped: limit 0.5 s"):
            backend.realtime_stats()  # asked before it counts as frozen: waits until it does
        waited_s = time.monotonic() - t0
        assert backend.frozen_s() is not None
        t0 = time.monotonic()
        with pytest.raises(HalError, match=r"render: the emulator process has published"):
            backend.render_frame()
        refused_s = time.monotonic() - t0
        t0 = time.monotonic()
        backend.close()
        close_s = time.monotonic() - t0
    finally:
        if _pid_alive(pid):
            os.kill(pid, signal.SIGCONT)
    assert waited_s < FROZEN_AFTER_S + 1.0 and refused_s < 0.5
    assert close_s < CLOSE_TIMEOUT_S + 1.0
    assert not _pid_alive(pid) and not (SHM / name).exists()


def test_a_frozen_emulator_mid_run_damps_and_the_runtime_ends_within_3_s(robot, models):
    """The emulator process SIGSTOPped mid-run, the planner in its own process: the loop
    damps (stale state) and everything after it (the summary's real-time statistics, the
    planner's and the emulator's ends) is over within 3 s of the fault (at main: 21.9 s)."""
    cfg = RunConfig(hal="mujoco", lockstep=False, duration_s=10.0, text="wave right hand")
    marks: dict[str, float] = {}
    with Runtime(cfg, models, robot=robot) as rt:
        pid = rt.backend.pid
        rt.loop.at(1.0, lambda: os.kill(pid, signal.SIGSTOP))

        def watch() -> None:  # when the supervisor damps, on the wall clock
            while not rt.loop.done and not rt.loop.sup.terminal:
                time.sleep(0.002)
            marks["fault"] = time.monotonic()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        t0 = time.monotonic()
        s = rt.run()
        watcher.join(1.0)
    marks["closed"] = time.monotonic()
    faults = [e for e in rt.recorder.events if e["kind"] == "fault"]
    assert s["final_mode"] == "DAMPING" and faults and "fault" in marks, faults
    assert faults[0]["fault"] in ("stale_state", "fault_flags"), faults  # MISSING_REPLY
    assert "error" in s["emulator_realtime"]  # said, not waited for
    assert marks["closed"] - marks["fault"] < 3.0, marks
    assert marks["closed"] - t0 < cfg.duration_s  # the run ended early
    assert not _pid_alive(pid)
