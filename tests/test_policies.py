"""Expert policies: the spec as data, load-time checks on the real holosoma ONNX model, the
velocity ↔ reference round trip, and the policy walking the real MuJoCo emulator through
the runtime (loop, supervisor, live TCP commands, pushes)."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.policies import (
    OnnxPolicy,
    PolicyTracker,
    available_specs,
    integrate_twist,
    load_spec,
    twist_from_frames,
)
from rbfm_sdk.policies.spec import SPEC_DIR, parse_spec
from rbfm_sdk.runtime.commands import send_command
from rbfm_sdk.runtime.runner import Push, RunConfig, Runtime

SPEC_YAML = SPEC_DIR / "holosoma_loco.yaml"


@pytest.fixture(scope="module")
def raw_spec():
    return yaml.safe_load(SPEC_YAML.read_text())


def spec_with(raw, tmp_path, edit):
    """A spec file of one's own: the shipped one edited, pointing at the same model."""
    raw = copy.deepcopy(raw)
    edit(raw)
    path = tmp_path / "my_policy.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_the_shipped_spec_describes_a_100_wide_observation(robot):
    assert "holosoma-loco" in available_specs()
    policy = OnnxPolicy(load_spec("holosoma-loco"), robot)
    # holosoma concatenates its terms alphabetically (policies/base.py sorts them)
    assert [name for name, *_ in policy._layout] == [
        "actions", "base_ang_vel", "command_ang_vel", "command_lin_vel", "cos_phase",
        "dof_pos", "dof_vel", "projected_gravity", "sin_phase"]
    assert policy.obs_dim == 100 and policy.joint_names == robot.joint_names
    # gains come from the ONNX metadata, in the policy's order, mapped by name
    hip = robot.joint_index("left_hip_roll_joint")
    assert policy.kp_nm_per_rad[hip] == pytest.approx(99.098427777)
    assert policy.kd_nm_s_per_rad[hip] == pytest.approx(6.308801854)
    knee = robot.joint_index("right_knee_joint")
    assert policy.default_q[knee] == pytest.approx(0.669)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: r["source"].update(sha256="0" * 64), "sha256"),
    (lambda r: r["model"].update(input="obs"), "model's inputs are actor_obs"),
    (lambda r: r["model"].update(output="actions"), "model's outputs are action"),
    (lambda r: r["observation"]["terms"].append({"name": "base_lin_vel"}),
     "make 103 values .* takes 100"),
    (lambda r: r["observation"].update(history_length=2), "make 200 values"),
    (lambda r: r["joints"].update(names_metadata="joint_names"), "has no 'joint_names'"),
    (lambda r: r["joints"]["default_q_rad"].pop("left_knee_joint"), "lacks .*left_knee_joint"),
    (lambda r: r["joints"]["default_q_rad"].update(left_knee_joint=3.5),
     "left_knee_joint = 3.5: outside"),
    (lambda r: r.update(rate_hz=100), "rate_hz = 100"),
])
def test_a_spec_that_does_not_match_its_model_is_refused(robot, raw_spec, tmp_path, edit,
                                                         message):
    path = spec_with(raw_spec, tmp_path, edit)
    with pytest.raises(ConfigError, match=message):
        OnnxPolicy(load_spec(str(path)), robot)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: r["observation"]["terms"].append({"name": "lidar"}), "unknown term.*valid"),
    (lambda r: r["observation"].update(order="random"), "order = random"),
    (lambda r: r["action"].update(scale=-1), "scale = -1"),
    (lambda r: r["action"].update(feedback="unclipped"), "feedback = unclipped"),
    (lambda r: r.pop("phase"), "no phase: section"),
    (lambda r: r["command"].update(vx_m_s=[0.2, 1.0]), "lo <= 0 <= hi"),
    (lambda r: r["command"].update(follow_gain=[1.0, 0.0, 1.0]), "follow_gain .* > 0"),
    (lambda r: r["command"].update(follow_gain=[1.0, 2.0]), "follow_gain: expected a list of 3"),
    (lambda r: r["source"].update(path="x.onnx"), "exactly one of 'package'"),
    (lambda r: r.update(extra=1), "unknown key.*extra"),
    (lambda r: r["observation"]["terms"].append({"name": "dof_vel"}), "dof_vel twice"),
])
def test_a_malformed_spec_names_the_field(raw_spec, tmp_path, edit, message):
    with pytest.raises(ConfigError, match=message):
        parse_spec(yaml.safe_load(spec_with(raw_spec, tmp_path, edit).read_text()),
                   source="my_policy.yaml")


def test_unknown_policy_names_the_shipped_ones():
    with pytest.raises(ConfigError, match="shipped: .*holosoma-loco"):
        load_spec("no-such-policy")


def test_phase_clock_follows_holosoma(robot):
    """Advances 2π/(50·1 s) per tick from [0, π]; a zero command holds both feet at π; the
    first moving tick after standing restarts at [0, π] (locomotion.py update_phase_time)."""
    policy = OnnxPolicy(load_spec("holosoma-loco"), robot)
    step = 2 * np.pi / 50
    walk, stand = np.array([0.5, 0, 0]), np.zeros(3)
    policy._advance_phase(walk)
    np.testing.assert_allclose(policy.phase, [step, -np.pi + step])
    policy._advance_phase(stand)
    np.testing.assert_allclose(policy.phase, [np.pi, np.pi])
    policy._advance_phase(walk)
    np.testing.assert_allclose(policy.phase, [0.0, np.pi])
    for _ in range(60):
        policy._advance_phase(walk)
    assert np.all(policy.phase >= -np.pi) and np.all(policy.phase < np.pi)


def test_observation_terms_are_read_from_the_state(robot):
    from rbfm_sdk.hal import create_backend

    policy = OnnxPolicy(load_spec("holosoma-loco"), robot)
    tilt = math3d.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.3)
    with create_backend("mujoco", robot, initial_root_quat_wxyz=tilt.tolist()) as hal:
        state = hal.read_state()
    obs = policy.observe(state, state.root, np.array([0.3, -0.2, 0.1]))[0]
    col = dict(zip([n for n, *_ in policy._layout],
                   np.cumsum([0] + [d for _, d, *_ in policy._layout])[:-1], strict=True))
    np.testing.assert_allclose(obs[col["command_lin_vel"]:][:2], [0.3, -0.2], atol=1e-6)
    np.testing.assert_allclose(obs[col["command_ang_vel"]], 0.1, atol=1e-6)
    # gravity in the pelvis frame of a body rolled by +0.3 rad about x
    np.testing.assert_allclose(obs[col["projected_gravity"]:][:3],
                               [0.0, -np.sin(0.3), -np.cos(0.3)], atol=1e-5)
    np.testing.assert_allclose(obs[col["dof_pos"]:][:29], state.q_rad - policy.default_q,
                               atol=1e-6)
    np.testing.assert_allclose(obs[col["dof_vel"]:][:29], 0.05 * state.dq_rad_s, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(vx=st.floats(-1, 1), vy=st.floats(-1, 1), wz=st.floats(-1.5, 1.5),
       yaw=st.floats(-3.1, 3.1), n=st.integers(1, 40))
def test_a_twist_integrated_into_frames_reads_back_exactly(vx, vy, wz, yaw, n):
    poses = integrate_twist(0.3, -0.7, yaw, np.array([vx, vy, wz]), n)
    start = np.zeros(36)
    start[0:2] = [0.3, -0.7]
    start[3:7] = math3d.from_yaw(yaw)
    end = np.zeros(36)
    end[0:2] = poses[-1, :2]
    end[3:7] = math3d.from_yaw(poses[-1, 2])
    np.testing.assert_allclose(twist_from_frames(start, end, n / 50), [vx, vy, wz], atol=1e-6)


def _run(robot, **kw):
    cfg = RunConfig(hal="mujoco", lockstep=True, policy="holosoma-loco", **kw)
    with Runtime(cfg, robot=robot) as rt:
        summary = rt.run()
        arrays = rt.recorder.arrays()
    return summary, arrays


def _displacement(arrays):
    m = arrays["measured"]
    yaws = np.unwrap(math3d.yaw(m[:, 3:7]))
    return m[-1, :2] - m[0, :2], float(yaws[-1] - yaws[0])


@pytest.mark.slow
def test_the_loco_expert_walks_forward_and_stands_in_the_emulator(robot):
    summary, arrays = _run(robot, duration_s=8.0, cmd_vel=(0.5, 0.0, 0.0))
    (dx, dy), _ = _displacement(arrays)
    assert summary["falls"] == 0 and summary["faults"] == 0
    assert dx > 2.0 and abs(dy) < 0.4, (dx, dy)  # measured: 2.6 m ahead
    # every command stayed in the joint limits (the supervisor's filter)
    q = arrays["command_q"]
    assert np.all(q >= robot.q_min - 1e-9) and np.all(q <= robot.q_max + 1e-9)
    summary, arrays = _run(robot, duration_s=6.0)
    (dx, dy), _ = _displacement(arrays)
    assert summary["falls"] == 0 and np.hypot(dx, dy) < 0.2


@pytest.mark.slow
def test_a_script_turns_the_expert_and_a_push_does_not_fell_it(robot):
    summary, arrays = _run(robot, duration_s=9.0, script="0:cmd_vel=0.4,0,0;3:cmd_vel=0,0,0.8",
                           pushes=(Push(t_s=5.0, body="pelvis", force_n=(0.0, 100.0, 0.0)),))
    _, turned = _displacement(arrays)
    assert summary["falls"] == 0
    assert turned > 2.5, turned  # 0.8 rad/s for 6 s


@pytest.mark.slow
def test_following_a_planned_turn_the_blended_expert_turns_slower_than_the_plan(robot):
    """The turn is a loop in the closed loop: the planner continues the turn it sees in the
    measured prefix. An expert that turns faster than the reference it follows makes every
    small planned turn grow (sent 1.3x, it turned the robot 1.14x the reference, and "walk
    to the left" spun 6 rad in 20 s). Measured on the emulator: the turn the policy achieves
    per unit sent; the blend's loop gain must stay below 1, the spec's calibration near 1."""
    from rbfm_sdk.policies.blend import BlendConfig

    spec = load_spec("holosoma-loco")
    wz_sent = 0.3 * spec.follow_gain[2]  # --cmd-vel 0.3,0,0.3 (a 0.3 rad/s reference)
    summary, arrays = _run(robot, duration_s=8.0, cmd_vel=(0.3, 0.0, 0.3))
    yaws = np.unwrap(math3d.yaw(arrays["measured"][:, 3:7]))
    t = np.arange(len(yaws)) / 50
    steady = t > 3.0
    achieved_per_sent = np.polyfit(t[steady], yaws[steady], 1)[0] / wz_sent
    assert summary["falls"] == 0
    assert 0.9 < achieved_per_sent * spec.follow_gain[2] < 1.1  # calibrated: measured 1.00
    loop_gain = achieved_per_sent * spec.follow_gain[2] * BlendConfig().turn_follow
    assert loop_gain < 0.8, loop_gain  # measured: 0.60


def test_the_blend_asks_the_expert_for_its_turn_follow_share_of_a_turn(robot):
    from rbfm_sdk.dynamics import ReferenceDynamics
    from rbfm_sdk.policies.blend import BlendConfig, GaitBlendTracker

    expert = PolicyTracker.load("holosoma-loco", robot)
    gain = np.array(expert.policy.spec.follow_gain)
    np.testing.assert_array_equal(expert.follow, gain)  # alone: the spec's calibration
    blend = GaitBlendTracker(expert, expert, BlendConfig(turn_follow=0.5, turn_follow_target=0.9),
                             feet=ReferenceDynamics(robot))
    np.testing.assert_allclose(expert.follow, gain * [1.0, 1.0, 0.5])
    blend.set_target(True)  # a target's bearing closes the turn: the larger share
    np.testing.assert_allclose(expert.follow, gain * [1.0, 1.0, 0.9])
    blend.set_target(False)
    np.testing.assert_allclose(expert.follow, gain * [1.0, 1.0, 0.5])
    with pytest.raises(ConfigError, match=r"turn_follow = 1.5: must be in \(0, 1\]"):
        BlendConfig(turn_follow=1.5)
    with pytest.raises(ConfigError, match=r"turn_follow_target = 0: must be in \(0, 1\]"):
        BlendConfig(turn_follow_target=0)


def test_the_loop_tells_the_blend_whether_its_requests_have_a_target(robot):
    """``Tracker.set_target`` (optional) is called with every request the loop posts: the
    demo bundle's gait blend sends its expert the planned turn whole while the planner is
    given a target, and its ``turn_follow`` share otherwise."""
    pytest.importorskip("onnxruntime")
    from rbfm_sdk.policies.blend import BlendConfig
    from rbfm_sdk.runtime.runner import RunConfig, Runtime

    gain = np.array(load_spec("holosoma-loco").follow_gain)
    share = {}
    for target in (None, (0.4, -0.2, 1.0)):
        with Runtime(RunConfig(hal="mujoco", lockstep=True, duration_s=1.5,
                               text="reach the target", target_w=target)) as rt:
            summary = rt.run()
            share[target is not None] = rt.loop.tracker.expert.follow[2] / gain[2]
        assert summary["planner_requests"] >= 2
    assert share[False] == pytest.approx(BlendConfig().turn_follow)
    assert share[True] == pytest.approx(BlendConfig().turn_follow_target)


@pytest.mark.slow
def test_cmd_vel_sent_over_the_socket_starts_a_walk(robot):
    cfg = RunConfig(hal="mujoco", lockstep=True, policy="holosoma-loco", duration_s=6.0, port=0)
    with Runtime(cfg, robot=robot) as rt:
        loop = rt.loop
        loop.clock.start()
        while loop.tick < 50:
            loop.step(cfg.duration_s)
        x_before = float(loop.frame[0])
        answer = send_command({"cmd_vel": [0.5, 0.0, 0.0]}, port=rt.server.port)
        while loop.tick < 250:
            loop.step(cfg.duration_s)
        x_after = float(loop.frame[0])
        twist = loop.tracker.twist.copy()
    assert answer["ok"]
    np.testing.assert_allclose(twist, [0.5, 0.0, 0.0], atol=1e-6)
    assert x_after - x_before > 0.8  # 4 s at ~0.38 m/s


def test_policy_runs_refuse_planner_commands():
    with pytest.raises(ConfigError, match="--policy .* not --text"):
        RunConfig(policy="holosoma-loco", text="walk forward")
    with pytest.raises(ConfigError, match="add --policy"):
        RunConfig(cmd_vel=(0.5, 0.0, 0.0))
    with pytest.raises(ConfigError, match="add --policy"):
        RunConfig(script="0:cmd_vel=0.5,0,0")


def test_policy_tracker_is_a_runtime_tracker(robot):
    from rbfm_sdk.interfaces import Tracker

    tracker = PolicyTracker.load("holosoma-loco", robot)
    assert isinstance(tracker, Tracker)
    assert tracker.goal_offsets[0] == 0


def test_the_expert_command_averages_the_pelvis_sway_out_over_a_gait_period(robot):
    from rbfm_sdk.hal import create_backend

    tracker = PolicyTracker.load("holosoma-loco", robot)
    with create_backend("mujoco", robot) as hal:
        state = hal.read_state()
    tracker.reset(state, state.root)

    def frame(k):  # 0.1 m/s sideways, swaying ±0.4 m/s once per 1 s gait cycle
        f = np.zeros(36)
        f[1] = 0.1 * k / 50 + 0.4 / (2 * np.pi) * np.sin(2 * np.pi * k / 50)
        f[2], f[3] = 0.78, 1.0
        return f

    lateral = []
    for k in range(150):
        tracker.act(state, state.root, np.stack([frame(k), frame(k + 10)]))
        lateral.append((tracker.last_twist[1], tracker.twist[1]))
    raw, mean = np.array(lateral[50:]).T
    assert raw.max() - raw.min() > 0.4  # what a 0.2 s window reads: the sway
    np.testing.assert_allclose(mean, 0.1, atol=0.01)  # the walk
    gain = tracker.policy.spec.follow_gain  # what the policy is sent for it
    np.testing.assert_allclose(tracker._sent, tracker.twist * np.array(gain))


def test_a_stepping_reference_stands_the_expert_only_once_it_has_stayed_still(robot):
    from rbfm_sdk.hal import create_backend
    from rbfm_sdk.policies.tracker import STAND_HOLD_S

    tracker = PolicyTracker.load("holosoma-loco", robot)
    tracker.stand_below = (0.04, 0.15)
    tracker.reference_steps = True  # a sidestep lifts a foot all along
    with create_backend("mujoco", robot) as hal:
        state = hal.read_state()
    tracker.reset(state, state.root)
    y, sent, below = 0.0, [], []

    def tick(v_m_s):  # the reference walks sideways at v_m_s
        nonlocal y
        y += v_m_s / 50
        goals = np.zeros((2, 36))
        goals[:, 1] = [y, y + v_m_s * 10 / 50]
        goals[:, 2], goals[:, 3] = 0.78, 1.0
        tracker.act(state, state.root, goals)
        sent.append(tracker._sent[1])
        below.append(np.hypot(*tracker.twist[:2]) < 0.04)

    for v, seconds in ((0.0, 0.5), (0.1, 1.5), (0.0, 0.6), (0.1, 1.0)):
        for _ in range(round(seconds * 50)):
            tick(v)
    hold = round(STAND_HOLD_S * 50)
    assert sent[0] == 0.0 and sent[-1] > 0.1  # a reset robot stands; a walk is sent
    dip = np.flatnonzero(below[100:])  # a 0.6 s pause: the twist dips, shorter than hold
    assert 0 < len(dip) < hold and all(sent[100 + i] > 0.0 for i in dip)
    for _ in range(100):  # the reference stops, drifting at 2 cm/s as standing chunks do
        tick(0.02)
    first = len(below) - 100 + below[-100:].index(True)
    assert all(v > 0.0 for v in sent[first:first + hold - 1])
    assert all(v == 0.0 for v in sent[first + hold:])
    for _ in range(100):  # walking again, then a reference that stops stepping: stands at once
        tick(0.1)
    tracker.reference_steps = False
    for _ in range(100):
        tick(0.02)
    first = len(below) - 100 + below[-100:].index(True)
    assert sent[first - 1] > 0.0 and all(v == 0.0 for v in sent[first:])


# ---------------------------------------------------------------- the gait blend


class _StillSkills:
    """A stand-in for the BFM tracker: fixed targets and gains (the lowest layer here)."""

    def __init__(self, robot):
        self.goal_offsets = (1, 2, 5)
        self.kp_nm_per_rad = np.full(robot.n_joints, 200.0)
        self.kd_nm_s_per_rad = np.full(robot.n_joints, 5.0)
        self.q = robot.default_q + 0.05
        self.resets = 0

    def reset(self, state, root):
        self.resets += 1

    def act(self, state, root, goals_w):
        assert goals_w.shape == (3, 36)
        return self.q


def _moving_goals(offsets, speed_m_s, k):
    goals = np.zeros((len(offsets), 36))
    goals[:, 0] = [speed_m_s * (k + o) / 50 for o in offsets]
    goals[:, 2] = 0.78
    goals[:, 3] = 1.0
    return goals


def test_the_blend_hands_a_walk_to_the_expert_and_blends_torques_exactly(robot):
    from rbfm_sdk.hal import create_backend
    from rbfm_sdk.policies.blend import BlendConfig, GaitBlendTracker

    skills = _StillSkills(robot)
    cfg = BlendConfig(arms="expert")  # every joint blended (the arms' own test is below)
    blend = GaitBlendTracker.with_expert(skills, "holosoma-loco", robot, cfg)
    assert blend.goal_offsets == (0, 1, 2, 5, 10)
    with create_backend("mujoco", robot) as hal:
        state = hal.read_state()
    blend.reset(state, state.root)
    assert skills.resets == 1
    for k in range(30):  # a standing reference: the BFM alone
        q = blend.act(state, state.root, _moving_goals(blend.goal_offsets, 0.0, k))
    assert blend.alpha == 0.0
    np.testing.assert_allclose(q, skills.q)
    np.testing.assert_allclose(blend.kp_nm_per_rad, skills.kp_nm_per_rad)
    alphas = []
    for k in range(30, 80):  # 0.4 m/s: the expert takes over after engage_s, over fade_s
        q = blend.act(state, state.root, _moving_goals(blend.goal_offsets, 0.4, k))
        alphas.append(blend.alpha)
        if 0.2 < blend.alpha < 0.8:
            a, e = blend.alpha, blend.expert
            q_e = e.policy._q_out
            for q_meas in (robot.default_q, robot.default_q - 0.1):
                tau = blend.kp_nm_per_rad * (q - q_meas)
                want = (a * e.kp_nm_per_rad * (q_e - q_meas)
                        + (1 - a) * skills.kp_nm_per_rad * (skills.q - q_meas))
                np.testing.assert_allclose(tau, want, atol=1e-9)
    engage = round(cfg.engage_s * 50)
    assert all(a == 0.0 for a in alphas[:engage - 1])  # a lurch shorter than engage_s: no
    assert alphas[-1] == 1.0 and np.all(np.diff(alphas) <= 1 / (50 * cfg.fade_s) + 1e-12)
    np.testing.assert_allclose(blend.kp_nm_per_rad, blend.expert.kp_nm_per_rad)


def _standing_blend(robot):
    """A gait blend over :class:`_StillSkills` and the loco expert, reset on the emulator's
    standing state: ``(blend, its config, the state)``."""
    from rbfm_sdk.hal import create_backend
    from rbfm_sdk.policies.blend import BlendConfig, GaitBlendTracker

    cfg = BlendConfig()
    blend = GaitBlendTracker.with_expert(_StillSkills(robot), "holosoma-loco", robot, cfg)
    with create_backend("mujoco", robot) as hal:
        state = hal.read_state()
    blend.reset(state, state.root)
    return blend, cfg, state


def test_with_arms_from_the_tracker_the_expert_walks_and_the_skill_holds_the_arms(robot):
    """``arms="tracker"``: a walk hands legs and waist to the expert, the arms stay with the
    skills tracker (gains and targets), and the expert observes its own arm targets at rest
    instead of the measured (reaching) arms."""
    from rbfm_sdk.hal import create_backend
    from rbfm_sdk.policies.blend import BlendConfig, GaitBlendTracker

    skills = _StillSkills(robot)
    blend = GaitBlendTracker.with_expert(skills, "holosoma-loco", robot,
                                         BlendConfig(arms="tracker"))
    arms = [i for i, n in enumerate(robot.joint_names)
            if "shoulder" in n or "elbow" in n or "wrist" in n]
    legs = [i for i in range(robot.n_joints) if i not in arms]
    assert len(arms) == 14 and arms == list(range(15, 29))
    with create_backend("mujoco", robot) as hal:
        state = hal.read_state()
    blend.reset(state, state.root)
    seen = []
    step = blend.expert.policy.step_staged  # the blend's act runs the policy's staged step

    def spy(st, root, cmd):
        seen.append(st.q_rad.copy())
        return (yield from step(st, root, cmd))

    blend.expert.policy.step_staged = spy
    reaching = replace(state, q_rad=state.q_rad + np.where(np.isin(
        np.arange(robot.n_joints), arms), 0.7, 0.0))
    for k in range(80):  # a walk at 0.4 m/s, the measured arms far from the expert's
        q = blend.act(reaching, state.root, _moving_goals(blend.goal_offsets, 0.4, k))
    assert blend.alpha == 1.0
    e = blend.expert
    np.testing.assert_allclose(q[arms], skills.q[arms])
    np.testing.assert_allclose(blend.kp_nm_per_rad[arms], skills.kp_nm_per_rad[arms])
    np.testing.assert_allclose(q[legs], e.policy._q_out[legs])
    np.testing.assert_allclose(blend.kp_nm_per_rad[legs], e.kp_nm_per_rad[legs])
    assert np.abs(seen[0][arms] - reaching.q_rad[arms]).max() == 0.0  # first tick: measured
    last_targets = e.policy._q_out[arms]
    assert np.abs(seen[-1][arms] - reaching.q_rad[arms]).min() > 0.3  # then its own targets
    assert np.abs(seen[-1][arms] - last_targets).max() < 0.3
    np.testing.assert_allclose(seen[-1][legs], reaching.q_rad[legs])
    with pytest.raises(ConfigError, match="arms = 'legs'"):
        BlendConfig(arms="legs")


@pytest.mark.parametrize("arms", ["tracker", "expert"])
def test_the_demo_blend_walks_with_the_arms_the_reference_asks_for(robot, arms):
    """The shipped bundle's tracker on a reference that walks at 0.4 m/s with both arms
    raised forward: the expert walks (``alpha`` 1) and the arms stay with the BFM tracker,
    raised as asked (``BlendConfig.arms`` = "tracker", the default). With the expert's arms
    they swing at its own pose; that held every arm-moving corpus walk outside the 100 mm
    MPJPE criterion of ``benchmarks/bench_tracker.py`` (locomotion with pushes: 70 % →
    100 % with the arms kept, 10 synthetic walks)."""
    from rbfm_sdk.bundle import load_bundle
    from rbfm_sdk.hal import create_backend
    from rbfm_sdk.hal.types import JointCommand
    from rbfm_sdk.policies.blend import GaitBlendTracker
    from rbfm_sdk.runtime.runner import DEMO_BUNDLE
    from rbfm_sdk.training.tracker_bc import reference_window, start_at_reference

    _, shipped, _ = load_bundle(DEMO_BUNDLE, robot, warmup=False)
    assert shipped.config.arms == "tracker"
    tracker = GaitBlendTracker.with_expert(shipped.skills, "holosoma-loco", robot,
                                           replace(shipped.config, arms=arms))
    n = 200
    t = np.arange(n) / 50
    ref = np.zeros((n, 36))
    ref[:, 0] = 0.4 * np.clip(t - 0.5, 0, None)  # 0.5 s standing, then 0.4 m/s
    ref[:, 2], ref[:, 3] = 0.78, 1.0
    ref[:, 7:] = robot.default_q
    shoulders = [7 + robot.joint_index(f"{s}_shoulder_pitch_joint") for s in ("left", "right")]
    ref[:, shoulders] = -1.0
    with create_backend("mujoco", robot) as hal:
        start_at_reference(hal, ref)
        state = hal.read_state()
        tracker.reset(state, state.root)
        for k in range(n - 1):
            q = tracker.act(state, state.root, reference_window(ref, k, tracker.goal_offsets))
            hal.write_command(JointCommand.position(robot, np.clip(q, robot.q_min, robot.q_max),
                                                    kp=tracker.kp_nm_per_rad,
                                                    kd=tracker.kd_nm_s_per_rad))
            hal.advance(0.02)
            state = hal.read_state()
    assert tracker.alpha == 1.0 and state.root.pos_m[2] > 0.6
    assert state.root.pos_m[0] > 0.5, state.root.pos_m  # it walked
    raised = state.q_rad[np.subtract(shoulders, 7)]
    if arms == "tracker":
        assert np.all(np.abs(raised + 1.0) < 0.25), raised
    else:
        assert np.all(np.abs(raised + 1.0) > 0.5), raised


def test_a_reference_that_steps_in_place_is_a_walk_even_without_root_speed(robot):
    from rbfm_sdk.dynamics import ReferenceDynamics

    blend, cfg, state = _standing_blend(robot)
    hip, knee = (robot.joint_names.index(j) for j in ("left_hip_pitch_joint", "left_knee_joint"))
    flat = _moving_goals(blend.goal_offsets, 0.0, 0)
    flat[:, 7:] = robot.default_q
    lifted = flat.copy()
    lifted[:, 7 + hip] -= 0.5
    lifted[:, 7 + knee] += 1.0
    feet = ReferenceDynamics(robot)
    assert feet.sole_lift_m(flat[0]) < 0.005 < cfg.step_on_m < feet.sole_lift_m(lifted[0])
    for _ in range(60):  # both feet down, the root still: the BFM alone
        blend.act(state, state.root, flat)
    assert blend.alpha == 0.0
    engage = round(cfg.engage_s * 50)
    for k in range(engage + 10):  # a step in place: held for step_hold_s between steps
        blend.act(state, state.root, lifted if k % 20 < 5 else flat)
    assert blend.walking and blend.alpha > 0.0


def _with_root(state, vx_m_s, held=False):
    import dataclasses

    root = dataclasses.replace(state.root, lin_vel_m_s=np.array([vx_m_s, 0.0, 0.0]), held=held)
    return dataclasses.replace(state, root=root), root


def test_a_stumble_calls_the_expert_at_once_and_a_lost_pelvis_never_hands_back(robot):
    blend, cfg, state = _standing_blend(robot)
    still = _moving_goals(blend.goal_offsets, 0.0, 0)
    for _ in range(round(cfg.rescue_after_s * 50)):
        blend.act(*_with_root(state, 0.0), still)
    # the BFM stumbles forward just as the reference starts to walk: no engage_s wait
    for k in range(round(cfg.engage_s * 50) - 1):
        blend.act(*_with_root(state, 0.6), _moving_goals(blend.goal_offsets, 0.2, k))
        if blend.rescuing:
            break
    assert blend.rescuing and blend.walking
    # the pelvis is lost (the pose held, the velocity reads zero): the expert stays on
    for _ in range(round(3 * cfg.settle_s * 50)):
        blend.act(*_with_root(state, 0.0, held=True), still)
    assert blend.walking and blend.alpha == 1.0
    # found again and still: handed back after settle_s, over fade_s
    for _ in range(round((cfg.settle_s + cfg.fade_s + cfg.speed_filter_s) * 50) + 5):
        blend.act(*_with_root(state, 0.0), still)
    assert not blend.walking and blend.alpha == 0.0


def _demo_variant(tmp_path, edit):
    import json
    import shutil

    from rbfm_sdk.runtime.runner import DEMO_BUNDLE

    out = tmp_path / "bundle"
    shutil.copytree(DEMO_BUNDLE, out)
    manifest = json.loads((out / "manifest.json").read_text())
    edit(manifest["locomotion_expert"])
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


@pytest.mark.parametrize(("edit", "message"), [
    (lambda e: e.update(model_sha256="0" * 64), "model_sha256 .* pins c9d310"),
    (lambda e: e.update(policy="no-such-policy"), "policy = 'no-such-policy': valid: holosoma"),
    (lambda e: e["blend"].update(fade_s=0), "fade_s = 0: must be a number > 0"),
    (lambda e: e["blend"].update(fade=1), "unexpected keyword argument 'fade'"),
    (lambda e: e.pop("blend"), "policy, model_sha256 and blend"),
])
def test_a_bundle_with_a_bad_locomotion_expert_is_rejected(robot, tmp_path, edit, message):
    from rbfm_sdk.bundle import read_manifest
    from rbfm_sdk.errors import BundleError

    with pytest.raises(BundleError, match=message):
        read_manifest(_demo_variant(tmp_path, edit), robot)


def _demo_run(robot, text, duration_s):
    """The shipped bundle, closed loop, lockstep: (summary, per-tick arrays, blend weights)."""
    from rbfm_sdk.runtime.runner import Runtime

    cfg = RunConfig(hal="mujoco", lockstep=True, duration_s=duration_s, text=text,
                    worker="thread")
    with Runtime(cfg, robot=robot) as rt:
        alphas = []
        rt.loop.on_tick = lambda k: alphas.append(rt.loop.tracker.alpha)
        summary = rt.run()
        arrays = rt.recorder.arrays()
    return summary, arrays, np.array(alphas)


@pytest.mark.slow
def test_the_demo_bundle_walks_forward_and_waves_in_the_closed_loop(robot):
    """The shipped bundle from a standstill: "walk forward" is handed to the expert and
    walks; "wave right hand" stays with the BFM tracker (the arm moves)."""
    summary, arrays, alphas = _demo_run(robot, "walk forward", 12.0)
    (dx, dy), _ = _displacement(arrays)
    assert summary["falls"] == 0
    assert np.hypot(dx, dy) > 1.5 and dx > 1.0, (dx, dy)  # measured: 1.92 m ahead, 1.24 m right
    assert np.mean(alphas) > 0.8
    summary, arrays, alphas = _demo_run(robot, "wave right hand", 8.0)
    right_arm = arrays["measured"][:, 7 + robot.joint_index("right_shoulder_roll_joint")]
    assert summary["falls"] == 0 and alphas.max() == 0.0
    assert np.ptp(right_arm) > 0.3
