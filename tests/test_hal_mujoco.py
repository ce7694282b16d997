from __future__ import annotations

import time

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.hal import Fault, JointCommand, create_backend
from rbfm_sdk.hal.mujoco_backend import ElasticBand, MujocoBackend, MujocoOptions
from tests.hal_contract import HalContract

DT = 0.002


class TestMujocoContract(HalContract):
    def make_backend(self, robot):
        return create_backend("mujoco", robot)

    def commands_sent(self, backend):
        return backend.commands_sent


def _stand(backend, robot, seconds: float) -> None:
    cmd = JointCommand.position(robot, robot.default_q)
    for _ in range(int(round(seconds / robot.control_dt_s))):
        backend.write_command(cmd)
        backend.advance(robot.control_dt_s)


def test_pd_law_and_torque_clamp_hold_at_every_physics_step(robot):
    rng = np.random.default_rng(3)
    n = robot.n_joints
    cmd = JointCommand(
        q_rad=np.clip(robot.default_q + rng.uniform(-0.3, 0.3, n), robot.q_min, robot.q_max),
        dq_rad_s=rng.uniform(-1, 1, n),
        kp_nm_per_rad=robot.kp * rng.uniform(0.5, 3.0, n),  # large enough to saturate some
        kd_nm_s_per_rad=robot.kd * rng.uniform(0.5, 2.0, n),
        tau_ff_nm=rng.uniform(-0.2, 0.2, n) * robot.tau_max,
    )
    clamped = 0
    with MujocoBackend(robot) as sim:
        sim.write_command(cmd)
        for _ in range(25):  # the law is applied with the q, dq of each step
            s = sim.read_state()
            law = (cmd.kp_nm_per_rad * (cmd.q_rad - s.q_rad)
                   + cmd.kd_nm_s_per_rad * (cmd.dq_rad_s - s.dq_rad_s) + cmd.tau_ff_nm)
            expected = np.clip(law, -robot.tau_max, robot.tau_max)
            np.testing.assert_allclose(s.tau_est_nm, expected, rtol=1e-9, atol=1e-9)
            clamped += int(np.sum(np.abs(law) > robot.tau_max))
            sim.advance(DT)
    assert clamped > 0  # the clamp was exercised, not just the linear law


def test_damping_mode_decays_joint_velocities(robot):
    arms = [robot.joint_index(n) for n in robot.joint_names if "wrist" in n or "elbow" in n]
    with MujocoBackend(robot, MujocoOptions(elastic_band=ElasticBand())) as sim:
        sim.write_command(JointCommand.damping(robot, robot.default_q))
        sim.data.qvel[6 + np.array(arms)] = 4.0
        s0 = sim.read_state()
        np.testing.assert_allclose(s0.tau_est_nm[arms], np.clip(-8.0 * 4.0, -robot.tau_max[arms],
                                                                 robot.tau_max[arms]))
        sim.advance(0.3)
        s1 = sim.read_state()
    assert np.all(np.abs(s1.dq_rad_s[arms]) < 0.1 * 4.0)
    assert np.all(sim.last_command.kp_nm_per_rad == 0)  # close() left the motors in damping


def test_close_sends_damping_after_a_stiff_command(robot):
    sim = MujocoBackend(robot)
    with sim:
        sim.write_command(JointCommand.position(robot, robot.default_q))
        sent = sim.commands_sent
    assert sim.commands_sent == sent + 1
    assert np.all(sim.model.actuator_biasprm[:, 1] == 0)  # kp 0
    np.testing.assert_allclose(sim.model.dof_damping[6:], robot.array("damping_nm_s_per_rad")
                               + robot.damping_mode.kd_nm_s_per_rad)  # kd 8 (implicit part)


def test_a_push_moves_the_pelvis(robot):
    def pelvis_vx(push: bool) -> float:
        with MujocoBackend(robot) as sim:
            _stand(sim, robot, 0.2)
            if push:
                sim.push("pelvis", [100.0, 0.0, 0.0], 0.1)
            _stand(sim, robot, 0.1)
            return float(sim.read_state().root.lin_vel_m_s[0])

    still, pushed = pelvis_vx(False), pelvis_vx(True)
    assert abs(still) < 0.05
    assert pushed - still > 0.1  # 10 N·s on 33 kg is ~0.3 m/s before the legs resist


def test_push_on_an_unknown_body_lists_the_bodies(robot):
    with MujocoBackend(robot) as sim, pytest.raises(HalError, match="no body 'torso'.*torso_link"):
        sim.push("torso", [1.0, 0, 0], 0.1)


def test_stands_on_pd_and_heats_the_loaded_motors(robot):
    with MujocoBackend(robot) as sim:
        _stand(sim, robot, 2.0)
        s = sim.read_state()
    assert s.root.ground_truth and s.root.pos_m[2] > 0.75
    assert np.abs(s.q_rad - robot.default_q).max() < 0.1
    knee, wrist = robot.joint_index("left_knee_joint"), robot.joint_index("left_wrist_yaw_joint")
    assert s.motor_temp_c[knee] > s.motor_temp_c[wrist] >= 35.0
    assert s.accel_m_s2[2] == pytest.approx(9.81, abs=0.5)  # standing still: gravity reaction


def _run(robot, seed: int, **options) -> np.ndarray:
    out = []
    with MujocoBackend(robot, MujocoOptions(seed=seed, **options)) as sim:
        for k in range(40):
            q = robot.default_q.copy()
            q[15] += 0.5 * np.sin(0.2 * k)  # left shoulder pitch
            sim.write_command(JointCommand.position(robot, q))
            sim.advance(robot.control_dt_s)
            s = sim.read_state()
            out.append(np.concatenate([s.q_rad, s.dq_rad_s, s.gyro_rad_s, s.root.pos_m]))
    return np.array(out)


def test_lockstep_is_deterministic(robot):
    np.testing.assert_array_equal(_run(robot, 0), _run(robot, 0))
    noisy = {"q_noise_rad": 0.01, "gyro_noise_rad_s": 0.01}
    np.testing.assert_array_equal(_run(robot, 5, **noisy), _run(robot, 5, **noisy))
    assert not np.array_equal(_run(robot, 5, **noisy), _run(robot, 6, **noisy))


def test_reading_the_state_does_not_perturb_the_physics(robot):
    def final_qpos(read_every_tick: bool) -> np.ndarray:
        with MujocoBackend(robot) as sim:
            for k in range(50):
                q = robot.default_q.copy()
                q[22] += 0.5 * np.sin(0.2 * k)  # right shoulder pitch
                sim.write_command(JointCommand.position(robot, q))
                sim.advance(robot.control_dt_s)
                if read_every_tick:
                    sim.read_state()
            return sim.data.qpos.copy()

    np.testing.assert_array_equal(final_qpos(True), final_qpos(False))


def test_state_and_command_latency(robot):
    opts = MujocoOptions(state_latency_s=0.01, command_latency_s=0.004)
    with MujocoBackend(robot, opts) as sim:
        sim.advance(0.02)
        assert sim.read_state().timestamp_s == pytest.approx(0.01)
        target = robot.default_q.copy()
        target[18] += 0.3
        sim.write_command(JointCommand.position(robot, target))
        sent = sim.commands_sent
        sim.advance(DT)
        assert sim.commands_sent == sent  # not yet at the motors
        sim.advance(DT)
        assert sim.commands_sent == sent + 1


def test_elastic_band_holds_a_limp_robot(robot):
    heights = {}
    for band in (None, ElasticBand()):
        with MujocoBackend(robot, MujocoOptions(elastic_band=band)) as sim:
            sim.write_command(JointCommand.damping(robot, robot.default_q))
            sim.advance(2.0)
            heights[band is not None] = sim.read_state().root.pos_m[2]
    assert heights[False] < 0.5 < 0.7 < heights[True]


def test_band_can_be_released(robot):
    with MujocoBackend(robot, MujocoOptions(elastic_band=ElasticBand())) as sim:
        sim.write_command(JointCommand.damping(robot, robot.default_q))
        sim.advance(1.0)
        hanging = sim.read_state().root.pos_m[2]
        sim.set_elastic_band(None)
        sim.advance(1.5)
        dropped = sim.read_state().root.pos_m[2]
    assert hanging > 0.8 and dropped < 0.5


def test_quaternion_noise_keeps_a_unit_quaternion_near_the_truth(robot):
    with MujocoBackend(robot, MujocoOptions(quat_noise_rad=0.01, seed=1)) as sim:
        s = sim.read_state()
    assert np.linalg.norm(s.imu_quat_wxyz) == pytest.approx(1.0)
    angle = 2 * np.arccos(min(1.0, abs(float(s.imu_quat_wxyz @ s.root.quat_wxyz))))
    assert 1e-4 < angle < 0.06


def test_hot_motors_are_flagged(robot):
    with MujocoBackend(robot, MujocoOptions(ambient_temp_c=95.0)) as sim:
        s = sim.read_state()
    assert Fault.OVER_TEMPERATURE in s.faults
    assert s.fault_joints == tuple(range(robot.n_joints))


def test_reset_puts_the_robot_at_rest_in_a_pose(robot):
    with MujocoBackend(robot) as sim:
        _stand(sim, robot, 0.1)
        t = sim.clock_s()
        q = np.zeros(robot.n_joints)
        sim.reset(q, [1.0, 2.0, 0.8], [1, 0, 0, 0])
        s = sim.read_state()
        np.testing.assert_allclose(s.q_rad, q, atol=1e-12)
        np.testing.assert_allclose(s.root.pos_m, [1.0, 2.0, 0.8])
        assert np.all(s.dq_rad_s == 0) and s.timestamp_s == pytest.approx(t)
        sim.reset(q)  # default root position: feet on the floor
        assert sim.read_state().root.pos_m[2] == pytest.approx(0.79186, abs=1e-4)  # fact sheet
        bad = robot.default_q.copy()
        bad[3] = 3.0
        with pytest.raises(ConfigError, match=r"reset.q_rad\[3\] \(left_knee_joint\) = 3"):
            sim.reset(bad)


def test_options_are_validated_by_name(robot):
    with pytest.raises(ConfigError, match=r"mujoco.timestep_s = 0.01: must be in \(0, 0.005\]"):
        MujocoOptions(timestep_s=0.01)
    with pytest.raises(ConfigError, match="mujoco.q_noise_rad = -1"):
        MujocoOptions(q_noise_rad=-1)
    q = robot.default_q.copy()
    q[20] = 2.0
    with pytest.raises(ConfigError, match=r"initial_q_rad\[20\] \(left_wrist_pitch_joint\)"):
        create_backend("mujoco", robot, initial_q_rad=q)
    with create_backend("mujoco", robot) as sim, pytest.raises(HalError, match="whole number"):
        sim.advance(0.003)


def test_realtime_mode_paces_physics_to_the_wall_clock(robot):
    sim = create_backend("mujoco", robot, lockstep=False)
    with sim:
        cmd = JointCommand.position(robot, robot.default_q)
        t_end = time.monotonic() + 0.3
        stamps = []
        while time.monotonic() < t_end:
            sim.write_command(cmd)
            stamps.append(sim.read_state().timestamp_s)
            time.sleep(0.02)
        stats = sim.realtime_stats()
        with pytest.raises(HalError, match="lockstep"):
            sim.advance(0.02)
    assert np.all(np.diff(stamps) > 0)
    assert stats.steps > 0 and stats.sim_s == pytest.approx(stats.steps * DT)
    assert stats.factor > 0 and stats.late_max_s >= stats.late_p50_s


def test_offscreen_frame(robot):
    with MujocoBackend(robot) as sim:
        frame = sim.render_frame(width=160, height=120)
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a scene, not a blank buffer
    with MujocoBackend(robot) as sim:
        plain = sim.render_frame(width=320, height=240)
        marked = sim.render_frame(width=320, height=240, markers=[np.array([0.3, 0.0, 0.95])])

    def orange(f: np.ndarray) -> int:
        r, g, b = (f[..., i].astype(int) for i in range(3))
        return int(np.count_nonzero((r > 100) & (r > g + 40) & (g > b + 15)))

    assert orange(plain) == 0 and orange(marked) >= 10  # the marker, in front of the robot


def test_the_integrator_example_drives_both_backends(robot):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "custom_controller.py"
    spec = importlib.util.spec_from_file_location("custom_controller", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    for name in ("mujoco", "mock"):
        backend = create_backend(name, robot)
        with backend:
            result = example.drive(backend, example.ArmWave(robot), 1.0)
        assert result["pelvis_height_m"] > 0.75, name
        assert result["max_tracking_error_rad"] < 0.3, name


def test_reset_can_start_the_robot_moving(robot):
    with MujocoBackend(robot) as backend:
        qvel = np.zeros(backend.model.nv)
        qvel[1] = 0.2  # 0.2 m/s to the left
        backend.reset(root_pos_m=[0.0, 0.0, 0.9], qvel=qvel)
        assert backend.read_state().root.lin_vel_m_s[1] == pytest.approx(0.2)
        with pytest.raises(HalError, match="qvel must be 35 finite numbers"):
            backend.reset(qvel=np.zeros(3))
