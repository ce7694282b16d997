"""The emulator does not lie: a MuJoCo instability is a fault (flagged, named, recorded,
damped), never a silent reset to the start pose; the motor temperature model stays physical
however absurd the input. Real MuJoCo physics throughout (lockstep, and the real-time
emulator process)."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from rbfm_sdk.hal import Fault, JointCommand, create_backend
from rbfm_sdk.hal.mujoco_backend import MujocoBackend
from rbfm_sdk.hal.mujoco_stability import WATCHED
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from tests.fixtures.models import write_fixture_models

RISE_C = 60.0  # the thermal model's rise at sustained peak torque (mujoco_backend)


def _stand(sim: MujocoBackend, robot, seconds: float) -> None:
    cmd = JointCommand.position(robot, robot.default_q)
    for _ in range(int(round(seconds / robot.control_dt_s))):
        sim.write_command(cmd)
        sim.advance(robot.control_dt_s)


def _counted(sim: MujocoBackend) -> bool:
    """Whether MuJoCo counted any of the watched warnings."""
    return bool(sim.data.warning.number[list(WATCHED)].any())


def test_a_1e308_n_push_is_a_named_fault_and_the_physics_halts_where_it_was(
        robot, tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    with MujocoBackend(robot) as sim:
        _stand(sim, robot, 0.5)
        before = sim.read_state()
        assert before.faults == Fault.NONE and before.fault_detail == ""
        sim.push("torso_link", (1e308, 0.0, 0.0), 0.1)
        sim.advance(robot.control_dt_s)
        hit = sim.read_state()
        _stand(sim, robot, 0.2)
        later = sim.read_state()
        assert _counted(sim)  # MuJoCo saw it (and reset its data meanwhile)
        assert sim.instability == later.fault_detail  # for the run's summary
        sim.reset()  # a chosen pose: the physics runs again, the flag is gone
        _stand(sim, robot, 0.1)
        again = sim.read_state()
    for s in (hit, later):
        assert Fault.EMULATOR_UNSTABLE in s.faults
        assert "MuJoCo mjWARN_BADQACC: NaN, inf or huge (> 1e10) acceleration" in s.fault_detail
        assert "by t = 0.520 s" in s.fault_detail
        assert "halted at its last good state" in s.fault_detail
        # the last good state, not MuJoCo's reset to the model's reference pose
        np.testing.assert_array_equal(s.root.pos_m, before.root.pos_m)
        np.testing.assert_array_equal(s.q_rad, before.q_rad)
    assert later.timestamp_s == pytest.approx(hit.timestamp_s + 0.2)  # time goes on
    assert again.faults == Fault.NONE and again.root.pos_m[2] > 0.7
    assert sim.instability is None
    # MuJoCo's message went to the log, not to a MUJOCO_LOG.TXT in the working directory
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert any("MuJoCo: Nan, Inf or huge value in QACC" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("seed", range(4))
def test_absurd_pushes_never_reset_the_robot_silently_nor_overheat_it(robot, seed):
    """Seeded random pushes from 1e3 to 1e300 N on random bodies: wherever MuJoCo counted a
    warning (and reset itself) the state says so; an unflagged state is never a jump back in
    MuJoCo's time (its reset sets time to 0) and never non-finite; the motors stay within
    ambient + RISE_C."""
    rng = np.random.default_rng(seed)
    with MujocoBackend(robot) as sim:
        bodies = [sim.model.body(i).name for i in range(1, sim.model.nbody)]
        _stand(sim, robot, 0.2)
        flagged = 0
        for _ in range(6):
            direction = rng.normal(size=3)
            force = 10.0 ** rng.uniform(3, 300) * direction / np.linalg.norm(direction)
            sim.push(str(rng.choice(bodies)), force, float(rng.uniform(0.01, 0.2)))
            for _ in range(10):
                t_before = sim.data.time
                sim.write_command(JointCommand.position(robot, robot.default_q))
                sim.advance(robot.control_dt_s)
                s = sim.read_state()
                unstable = Fault.EMULATOR_UNSTABLE in s.faults
                assert unstable or not _counted(sim), "MuJoCo warned, the state did not say"
                assert unstable or sim.data.time > t_before, "time jumped back: a reset"
                assert s.finite and np.isfinite(s.root.pos_m).all()
                assert s.motor_temp_c.max() <= sim.options.ambient_temp_c + RISE_C + 1e-9
                flagged += unstable
            if flagged:
                break
    assert flagged or not _counted(sim)


def test_the_motor_temperature_saturates_at_ambient_plus_the_rise(robot):
    """Whatever the torques MuJoCo reports (an exploding simulation's included), the motor
    model heats with the driver's clamped torque: after many time constants at any load it
    sits at most RISE_C above ambient (a 1e7 N push read millions of °C at main)."""
    rng = np.random.default_rng(0)
    with MujocoBackend(robot) as sim:
        _stand(sim, robot, 0.1)
        for scale in (1.0, 1e3, 1e12, 1e300):
            sim.data.actuator_force[:] = scale * rng.normal(size=robot.n_joints)
            sim.data.qvel[6:] = scale * rng.normal(size=robot.n_joints)
            sim._heat(1e5)  # ~800 thermal time constants in one step
            temp = sim.motor_temp_c
            assert np.isfinite(temp).all()
            assert temp.max() <= sim.options.ambient_temp_c + RISE_C + 1e-6, scale
        sim.data.actuator_force[:] = robot.tau_max * 10  # every motor far past its peak
        sim.data.qvel[:] = 0.0
        sim._heat(1e5)
        np.testing.assert_allclose(sim.motor_temp_c, sim.options.ambient_temp_c + RISE_C)


def test_the_runtime_damps_and_records_an_emulator_instability(robot, tmp_path):
    """Lockstep closed loop, a 1e308 N push at 1 s: the supervisor damps on that tick with
    the fault kind ``emulator_unstable`` naming MuJoCo's warning, and the recorded pelvis
    never jumps (no teleport to the start pose)."""
    models = write_fixture_models(tmp_path / "models", robot)
    cfg = RunConfig(hal="mujoco", lockstep=True, worker="thread", duration_s=3.0,
                    text="wave right hand")
    with Runtime(cfg, models, robot=robot) as rt:
        rt.loop.at(1.0, lambda: rt.backend.push("torso_link", (1e308, 0.0, 0.0), 0.1))
        s = rt.run()
    faults = [e for e in rt.recorder.events if e["kind"] == "fault"]
    assert s["final_mode"] == "DAMPING"
    assert [f["fault"] for f in faults] == ["emulator_unstable"], faults
    assert "mjWARN_BADQACC" in faults[0]["detail"]
    a = rt.recorder.arrays()
    t_fault = (faults[0]["tick"] - a["tick"][0]) * robot.control_dt_s
    assert 1.0 <= t_fault <= 1.1
    root = a["measured"][:, 0:3]
    assert np.abs(np.diff(root, axis=0)).max() < 0.05  # m per tick: no teleport


def test_the_emulator_process_passes_the_instability_through(robot):
    """Real time, the emulator in its own process: the flag and its detail travel through
    the shared-memory sample like the rest of the state."""
    backend = create_backend("mujoco", robot, lockstep=False)
    with backend:
        backend.write_command(JointCommand.position(robot, robot.default_q))
        time.sleep(0.1)
        before = backend.read_state()
        assert Fault.EMULATOR_UNSTABLE not in before.faults
        backend.push("torso_link", (0.0, 1e308, 0.0), 0.05)
        t_end, s = time.monotonic() + 5.0, before
        while time.monotonic() < t_end and Fault.EMULATOR_UNSTABLE not in s.faults:
            time.sleep(0.01)
            s = backend.read_state()
        time.sleep(0.1)
        later = backend.read_state()
        said = backend.instability
    assert said == later.fault_detail
    assert Fault.EMULATOR_UNSTABLE in s.faults, s.faults
    assert "mjWARN_BADQACC" in s.fault_detail and "halted" in s.fault_detail
    assert Fault.EMULATOR_UNSTABLE in later.faults and later.timestamp_s > s.timestamp_s
    np.testing.assert_array_equal(later.root.pos_m, s.root.pos_m)  # halted: no motion
    assert abs(s.root.pos_m[2] - before.root.pos_m[2]) < 0.2  # and no reset to the origin


def test_mujoco_itself_resets_without_the_watch(robot):
    """Why the watch exists: MuJoCo's own answer to a 1e308 N push is to reset its data to
    the model's reference pose and its time to 0, silently as far as the state goes."""
    with MujocoBackend(robot) as sim:
        _stand(sim, robot, 0.2)
        m, d = sim.model, sim.data
        d.xfrc_applied[sim._body_id("torso_link"), 0] = 1e308
        mujoco.mj_step(m, d)
        assert d.time < 0.01 and d.warning.number[mujoco.mjtWarning.mjWARN_BADQACC] == 1
        np.testing.assert_allclose(d.qpos, m.qpos0, atol=1e-3)  # one step after the reset


def test_a_non_finite_velocity_is_caught_before_mujoco_sees_it(robot):
    """The state a batch of steps ends in can be non-finite before MuJoCo's next step
    counts it: the watch catches it itself and names the joint."""
    from rbfm_sdk.hal.mujoco_stability import NON_FINITE, StabilityWatch, describe

    with MujocoBackend(robot) as sim:
        watch = StabilityWatch(sim.data)
        assert not watch.check(10)
        sim.data.qvel[7] = np.inf
        assert watch.check(12) and watch.code == NON_FINITE and watch.info == 7
        sim.data.qvel[7] = 0.0
        assert watch.check(13) and watch.step == 12  # latched: the first cause stays
        detail = describe(watch.code, watch.info, watch.step, 0.002, robot.joint_names)
        assert detail.startswith("mujoco: non-finite velocity at dof 7 (left_hip_roll_joint) "
                                 "by t = 0.024 s")
        watch.clear()
        assert not watch.unstable and not watch.check(14)

