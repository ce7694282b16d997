"""JointCommand.validate's one-comparison fast path (hal/types.py) accepts exactly the
commands the field-by-field check accepts, and a refused command names the same field and
joint: random commands around the limits, on them, with NaN / inf, and a robot whose limit
is infinite."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rbfm_sdk.errors import CommandError
from rbfm_sdk.hal.types import JointCommand

FIELDS = ("q_rad", "dq_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "tau_ff_nm")


def _limits(robot):
    n = robot.n_joints
    return {"q_rad": (robot.q_min, robot.q_max), "dq_rad_s": (-robot.dq_max, robot.dq_max),
            "kp_nm_per_rad": (np.zeros(n), robot.kp_max),
            "kd_nm_s_per_rad": (np.zeros(n), robot.kd_max),
            "tau_ff_nm": (-robot.tau_max, robot.tau_max)}


def _reference(cmd: JointCommand, robot) -> tuple[str, int] | None:
    """The first (field, joint) the field-by-field rule refuses, or None."""
    for field, (lo, hi) in _limits(robot).items():
        v = np.asarray(getattr(cmd, field))
        bad = ~np.isfinite(v) | (v < lo) | (v > hi)
        if bad.any():
            return field, int(np.flatnonzero(bad)[0])
    return None


def _random_command(rng: np.random.Generator, robot) -> JointCommand:
    """In range everywhere (some values exactly on a limit); half of them then get one to
    three entries outside a limit, NaN or +-inf, in random fields and joints."""
    n = robot.n_joints
    lim = _limits(robot)
    values = {}
    for field, (lo, hi) in lim.items():
        v = lo + rng.uniform(0.0, 1.0, n) * (hi - lo)
        pick = rng.random(n)
        values[field] = np.where(pick < 0.1, lo, np.where(pick > 0.9, hi, v))
    if rng.random() < 0.5:
        for _ in range(int(rng.integers(1, 4))):
            field = FIELDS[int(rng.integers(len(FIELDS)))]
            j = int(rng.integers(n))
            lo, hi = lim[field]
            values[field][j] = rng.choice([np.nan, np.inf, -np.inf,
                                           lo[j] - 1e-9 - abs(lo[j]) * 1e-12,
                                           hi[j] + 1e-9 + abs(hi[j]) * 1e-12,
                                           lo[j] - rng.uniform(0, 10), hi[j] + rng.uniform(0, 10)])
    return JointCommand(**values)


def test_fast_path_agrees_with_the_field_by_field_rule(robot):
    rng = np.random.default_rng(0)
    accepted = refused = 0
    for _ in range(3000):
        cmd = _random_command(rng, robot)
        want = _reference(cmd, robot)
        if want is None:
            cmd.validate(robot)
            accepted += 1
            continue
        field, joint = want
        with pytest.raises(CommandError, match=rf"JointCommand\.{field}\[{joint}\] "):
            cmd.validate(robot)
        refused += 1
    assert accepted > 1000 and refused > 1000  # both paths exercised


def test_an_infinite_limit_still_refuses_an_infinite_value(robot):
    """With +inf as a limit the fast path cannot tell +inf from in range: it must defer."""
    joints = list(robot.joints)
    joints[0] = replace(joints[0], dq_max_rad_s=float("inf"))
    inf_robot = replace(robot, joints=tuple(joints), _arrays={})
    good = JointCommand.position(inf_robot, inf_robot.default_q)
    good.validate(inf_robot)
    dq = np.zeros(inf_robot.n_joints)
    dq[0] = np.inf
    with pytest.raises(CommandError, match=r"dq_rad_s\[0\]"):
        JointCommand(**{**good.__dict__, "dq_rad_s": dq}).validate(inf_robot)
    dq[0] = 1e300  # finite and within the infinite limit: accepted
    JointCommand(**{**good.__dict__, "dq_rad_s": dq}).validate(inf_robot)
