"""The whole closed loop through real CAN frames: the ``can`` backend commanding the MuJoCo
emulator through the motor bank on python-can ``virtual`` buses, in lockstep, against the
emulator driven directly with the same commands.

The frame path adds nothing but quantisation: driven with the command as the motors decode
it, the direct run matches the CAN run to half a reply step. Against the unquantised command
the runs differ a little more because zero is not on the 12-bit grid of a symmetric MIT
range: a zero velocity / feed-forward torque target goes out as +half a step (e.g. +0.024 N·m
on ±100 N·m), which the soft kp-40 arm joints feel as ~1e-3 rad.
"""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from rbfm_sdk.hal import JointCommand, create_backend
from rbfm_sdk.hal.can_bank import decoded_by_motors
from rbfm_sdk.hal.can_config import load_can_map

HOLD_S = 2.0


def _run(backend, robot, command: JointCommand) -> tuple[np.ndarray, np.ndarray]:
    """Hold ``command`` for HOLD_S; (T, n) measured q and dq after every tick."""
    qs, dqs = [], []
    with backend:
        for _ in range(round(HOLD_S / robot.control_dt_s)):
            backend.write_command(command)
            backend.advance(robot.control_dt_s)
            s = backend.read_state()
            qs.append(s.q_rad)
            dqs.append(s.dq_rad_s)
    return np.array(qs), np.array(dqs)


@pytest.fixture(scope="module")
def runs(robot):
    can_map = load_can_map(robot)
    hold = JointCommand.position(robot, robot.default_q)
    channels = tuple(f"loop-{uuid.uuid4().hex[:8]}-{c}" for c in can_map.channels)
    over_can = _run(create_backend("can", robot, lockstep=True, emulator="mujoco",
                                   channels=channels), robot, hold)
    direct = _run(create_backend("mujoco", robot), robot, hold)
    decoded = _run(create_backend("mujoco", robot), robot,
                   decoded_by_motors(robot, can_map, hold))
    return can_map, over_can, direct, decoded


def test_can_loop_equals_the_emulator_up_to_reply_quantisation(runs):
    can_map, (q_can, dq_can), _, (q_dec, dq_dec) = runs
    rng = can_map.range_arrays()
    half_q = (rng["position_rad"][:, 1] - rng["position_rad"][:, 0]) / 65535 / 2
    half_dq = (rng["velocity_rad_s"][:, 1] - rng["velocity_rad_s"][:, 0]) / 4095 / 2
    assert np.all(np.abs(q_can - q_dec) <= half_q * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(dq_can - dq_dec) <= half_dq * (1 + 1e-9) + 1e-12)


def test_can_loop_holds_the_pose_like_the_direct_emulator(runs, robot):
    _, (q_can, _), (q_direct, _), _ = runs
    assert np.max(np.abs(q_can - q_direct)) < 3e-3  # measured 1.3e-3 rad (5 s: same)
    assert np.max(np.abs(q_can[-1] - robot.default_q)) < 0.1  # and it is still standing there
