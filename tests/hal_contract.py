"""The one HAL contract, run against every backend. Subclass :class:`HalContract` and
implement ``make_backend(robot)``; see ``test_hal_mock.py``."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.errors import CommandError, HalError
from rbfm_sdk.hal import JointCommand, RobotBackend, RobotState


class HalContract:
    """Lifecycle, state shape, command validation — identical for every backend."""

    def make_backend(self, robot) -> RobotBackend:  # pragma: no cover - abstract
        raise NotImplementedError

    @pytest.fixture
    def backend(self, robot):
        b = self.make_backend(robot)
        yield b
        b.close()

    def test_read_before_connect_fails(self, backend):
        with pytest.raises(HalError, match="before connect"):
            backend.read_state()

    def test_context_manager_connects_and_closes(self, backend):
        with backend as b:
            assert b.connected
        assert not backend.connected

    def test_close_is_idempotent(self, backend):
        backend.connect()
        backend.close()
        backend.close()
        with pytest.raises(HalError):
            backend.read_state()

    def test_close_without_connect(self, backend):
        backend.close()
        backend.close()

    def test_state_has_the_documented_shapes(self, backend, robot):
        n = robot.n_joints
        with backend:
            s = backend.read_state()
        assert isinstance(s, RobotState)
        for field in ("q_rad", "dq_rad_s", "tau_est_nm", "motor_temp_c"):
            assert getattr(s, field).shape == (n,), field
        assert s.imu_quat_wxyz.shape == (4,)
        assert abs(np.linalg.norm(s.imu_quat_wxyz) - 1.0) < 1e-6
        assert s.gyro_rad_s.shape == (3,) and s.accel_m_s2.shape == (3,)
        assert s.finite
        assert np.isfinite(s.timestamp_s)

    def test_timestamps_are_monotonic(self, backend, robot):
        with backend:
            t = []
            for _ in range(3):
                backend.write_command(JointCommand.position(robot, robot.default_q))
                if backend.lockstep:
                    backend.advance(robot.control_dt_s)
                t.append(backend.read_state().timestamp_s)
        assert t[0] <= t[1] <= t[2]
        if backend.lockstep:
            assert t[2] > t[0]

    @pytest.mark.parametrize(
        "field, joint, value, match",
        [
            ("q_rad", 3, 3.5, r"q_rad\[3\] \(left_knee_joint\) = 3.5.*\[-0.087267, 2.8798\]"),
            ("q_rad", 0, np.nan, r"q_rad\[0\] \(left_hip_pitch_joint\) = nan"),
            ("kp_nm_per_rad", 20, -1.0, r"kp_nm_per_rad\[20\] \(left_wrist_pitch_joint\)"),
            ("tau_ff_nm", 28, 6.0, r"tau_ff_nm\[28\] \(right_wrist_yaw_joint\).*\[-5, 5\]"),
            ("dq_rad_s", 9, -25.0, r"dq_rad_s\[9\] \(right_knee_joint\).*\[-20, 20\]"),
        ],
    )
    def test_bad_command_is_refused_and_nothing_is_sent(
        self, backend, robot, field, joint, value, match
    ):
        good = JointCommand.position(robot, robot.default_q)
        bad_values = getattr(good, field).copy()
        bad_values[joint] = value
        bad = JointCommand(**{**good.__dict__, field: bad_values})
        with backend:
            sent_before = self.commands_sent(backend)
            with pytest.raises(CommandError, match=match):
                backend.write_command(bad)
            assert self.commands_sent(backend) == sent_before

    def test_wrong_length_command_is_refused(self, backend, robot):
        good = JointCommand.position(robot, robot.default_q)
        bad = JointCommand(**{**good.__dict__, "q_rad": np.zeros(12)})
        with backend:
            with pytest.raises(CommandError, match=r"q_rad: shape \(12,\), expected \(29,\)"):
                backend.write_command(bad)

    def test_damping_command_is_valid(self, backend, robot):
        with backend:
            s = backend.read_state()
            cmd = JointCommand.damping(robot, s.q_rad)
            assert np.all(cmd.kp_nm_per_rad == 0) and np.all(cmd.kd_nm_s_per_rad > 0)
            backend.write_command(cmd)

    def commands_sent(self, backend) -> int:
        """How many commands reached the (emulated) motors; backends override if they can."""
        return getattr(backend, "commands_sent", 0)
