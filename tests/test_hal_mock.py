from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.errors import BackendNotFoundError, ConfigError, HalTimeoutError
from rbfm_sdk.hal import Fault, JointCommand, create_backend
from rbfm_sdk.hal.mock import MockBackend, MockFault
from tests.hal_contract import HalContract


class TestMockContract(HalContract):
    def make_backend(self, robot):
        return create_backend("mock", robot)

    def commands_sent(self, backend):
        return len(backend.commands)


def test_unknown_backend_lists_the_valid_names(robot):
    with pytest.raises(BackendNotFoundError, match="no HAL backend 'mujuco'; available: .*mock"):
        create_backend("mujuco", robot)


def test_unknown_option_lists_the_valid_ones(robot):
    with pytest.raises(ConfigError, match="unknown option.*dtt.*valid: .*dt_s"):
        create_backend("mock", robot, dtt=0.1)


def test_ideal_servo_follows_commands(robot):
    target = robot.default_q.copy()
    target[18] = 1.2  # left elbow
    with create_backend("mock", robot) as mock:
        mock.write_command(JointCommand.position(robot, target))
        mock.advance(0.02)
        s = mock.read_state()
    assert s.q_rad[18] == pytest.approx(1.2)
    assert s.dq_rad_s[18] == pytest.approx((1.2 - robot.default_q[18]) / 0.02)


def test_records_every_command_and_damps_on_close(robot):
    mock = MockBackend(robot)
    with mock:
        for _ in range(3):
            mock.write_command(JointCommand.position(robot, robot.default_q))
    assert len(mock.commands) == 4
    assert np.all(mock.commands[-1].kp_nm_per_rad == 0)


def test_injected_faults_fire_on_cue(robot):
    mock = MockBackend(robot)
    mock.inject(MockFault.READ_TIMEOUT, at_read=1)
    mock.inject(MockFault.NAN_STATE, at_read=2, count=2)
    mock.inject(MockFault.STALE_STATE, at_read=4)
    mock.inject(MockFault.DROP_COMMAND, at_write=0)
    with mock:
        assert mock.read_state().faults == Fault.NONE
        with pytest.raises(HalTimeoutError):
            mock.read_state()
        for _ in range(2):
            s = mock.read_state()
            assert Fault.NON_FINITE in s.faults and not s.finite
        mock.advance(0.02)
        stale = mock.read_state()
        assert Fault.STALE in stale.faults and stale.timestamp_s == 0.0
        mock.write_command(JointCommand.position(robot, robot.default_q))
        assert mock.dropped_commands == 1 and not mock.commands


def test_recording_is_replayed_at_its_rate(robot, tmp_path):
    q = np.tile(robot.default_q, (5, 1))
    q[:, 0] = np.linspace(-0.1, 0.3, 5)
    np.savez(tmp_path / "rec.npz", q=q, dq=np.zeros_like(q))
    with create_backend("mock", robot, recording=str(tmp_path / "rec.npz"), dt_s=0.02) as mock:
        mock.advance(0.04)
        assert mock.read_state().q_rad[0] == pytest.approx(0.1)


def test_bad_recording_names_the_array(robot, tmp_path):
    np.savez(tmp_path / "rec.npz", q=np.zeros((5, 12)), dq=np.zeros((5, 12)))
    with pytest.raises(ConfigError, match=r"'q' must be \(T, 29\)"):
        create_backend("mock", robot, recording=str(tmp_path / "rec.npz"))
