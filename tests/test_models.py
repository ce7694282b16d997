"""Planner and tracker networks: shapes, masks, guidance, seeding, attention structure,
observation building. Small configs, seeded random inputs, eager torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.math3d import from_yaw, mul, rotate
from rbfm_sdk.models.adapters import ModelTracker, torch_step_fn
from rbfm_sdk.models.diffusion import (
    cosine_alphas_cumprod,
    ddim_timesteps,
    q_sample,
    seeded_normal,
    seeded_normal_np,
)
from rbfm_sdk.models.layers import Attention, apply_rope, rope_tables
from rbfm_sdk.models.observation import ObservationBuilder, ObsSpec, goal_features
from rbfm_sdk.models.planner import (
    PlannerConfig,
    PlannerSampler,
    StaticPlannerSampler,
    build_planner,
)
from rbfm_sdk.models.tracker import TrackerConfig, build_tracker

TINY_PLANNER = PlannerConfig(n_layers=2, d_model=32, n_heads=4, text_dim=16, sample_steps=3)
TINY_TRACKER = TrackerConfig(n_layers=2, d_model=32, n_heads=4)


@pytest.fixture(scope="module")
def sampler() -> PlannerSampler:
    torch.manual_seed(1)
    return build_planner(TINY_PLANNER)


def _inputs(seed: int, cfg: PlannerConfig = TINY_PLANNER):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(cfg.prefix_len, 36, generator=g), torch.randn(cfg.text_dim, generator=g),
            torch.randn(3, generator=g))


# ------------------------------------------------------------------ diffusion pieces


def test_schedule_and_timesteps():
    ac = cosine_alphas_cumprod(1000)
    assert ac.shape == (1000,) and torch.all(ac[1:] < ac[:-1]) and 0 < ac[-1] < ac[0] < 1
    ts = ddim_timesteps(1000, 5)
    assert ts.tolist() == [999, 749, 500, 250, 0]
    with pytest.raises(ValueError, match="sample_steps"):
        ddim_timesteps(10, 11)


def test_q_sample_matches_formula():
    ac = cosine_alphas_cumprod(100)
    x0, noise = torch.randn(3, 4, 5), torch.randn(3, 4, 5)
    t = torch.tensor([0, 50, 99])
    xt = q_sample(x0, t, noise, ac)
    for i in range(3):
        ab = ac[t[i]]
        torch.testing.assert_close(xt[i], ab.sqrt() * x0[i] + (1 - ab).sqrt() * noise[i])


def test_seeded_normal_is_deterministic_standard_and_engine_independent():
    a, b, c = seeded_normal(100_000, 7), seeded_normal(100_000, 7), seeded_normal(100_000, 8)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert abs(a.mean().item()) < 0.02 and abs(a.std().item() - 1.0) < 0.02
    assert abs(torch.corrcoef(torch.stack([a, c]))[0, 1].item()) < 0.02
    big = seeded_normal(16, 2**40 + 3)  # 64-bit seeds mix their high half in
    assert not torch.equal(big, seeded_normal(16, 3))
    scripted = torch.jit.script(seeded_normal)
    assert torch.equal(scripted(1000, 123), seeded_normal(1000, 123))
    for seed in (0, 123, 2**40 + 3, 2**63 - 1):  # the numpy twin draws the same numbers
        np.testing.assert_array_equal(seeded_normal_np(1000, seed), seeded_normal(1000, seed))


# ------------------------------------------------------------------ planner


def test_planner_forward_shapes_and_normalisation(sampler):
    net, cfg = sampler.net, TINY_PLANNER
    b = 3
    x0 = net(torch.randn(b, cfg.chunk_len, 36), torch.tensor([0, 10, 999]),
             torch.randn(b, cfg.prefix_len, 36), torch.randn(b, cfg.text_dim),
             torch.tensor([True, False, True]), torch.randn(b, 3),
             torch.tensor([False, True, True]))
    assert x0.shape == (b, cfg.chunk_len, 36)
    noisy = net.q_sample(x0, torch.tensor([5, 5, 5]), torch.randn_like(x0))
    assert noisy.shape == x0.shape
    frames = torch.randn(4, 36)
    net2 = build_planner(cfg).net
    net2.set_normalization(torch.randn(36), torch.rand(36) + 0.5)
    torch.testing.assert_close(net2.denormalize(net2.normalize(frames)), frames)


@pytest.mark.parametrize("cond", ["text", "target"])
def test_masked_condition_is_ignored_present_condition_is_used(sampler, cond):
    net, cfg = sampler.net, TINY_PLANNER
    g = torch.Generator().manual_seed(3)
    x_t, prefix = torch.randn(1, cfg.chunk_len, 36, generator=g), torch.randn(1, 20, 36)
    t = torch.tensor([400])

    def run(text, target, present):
        text_mask = torch.tensor([present if cond == "text" else True])
        target_mask = torch.tensor([present if cond == "target" else True])
        return net(x_t, t, prefix, text, text_mask, target, target_mask)

    text_a, text_b = torch.randn(1, cfg.text_dim), torch.randn(1, cfg.text_dim)
    target_a, target_b = torch.randn(1, 3), torch.randn(1, 3)
    if cond == "text":
        args_a, args_b = (text_a, target_a), (text_b, target_a)
    else:
        args_a, args_b = (text_a, target_a), (text_a, target_b)
    torch.testing.assert_close(run(*args_a, False), run(*args_b, False))
    assert not torch.allclose(run(*args_a, True), run(*args_b, True))


def test_sampler_shapes_unit_quaternions_and_seed_determinism(sampler):
    prefix, text, target = _inputs(0)
    with torch.inference_mode():
        a = sampler(prefix, text, target, True, True, 5, 2.5, 1.5)
        b = sampler(prefix, text, target, True, True, 5, 2.5, 1.5)
        c = sampler(prefix, text, target, True, True, 6, 2.5, 1.5)
    assert a.shape == (TINY_PLANNER.chunk_len, 36)
    assert torch.equal(a, b) and not torch.allclose(a, c)
    torch.testing.assert_close(a[:, 3:7].norm(dim=-1), torch.ones(40))


def _reference_ddim(sampler: PlannerSampler, prefix, text, target, has_text, has_target, seed):
    """A plain DDIM loop with one conditional branch (no guidance), written independently."""
    net, cfg = sampler.net, TINY_PLANNER
    x = seeded_normal(cfg.chunk_len * 36, seed).view(1, cfg.chunk_len, 36)
    ac = net.alphas_cumprod
    ts = ddim_timesteps(cfg.train_steps, cfg.sample_steps).tolist()
    for i, t in enumerate(ts):
        x0 = net(x, torch.tensor([t]), net.normalize(prefix)[None], text[None],
                 torch.tensor([has_text]), target[None], torch.tensor([has_target]))
        if i + 1 == len(ts):
            x = x0
        else:
            eps = (x - ac[t].sqrt() * x0) / (1 - ac[t]).sqrt()
            x = ac[ts[i + 1]].sqrt() * x0 + (1 - ac[ts[i + 1]]).sqrt() * eps
    out = net.denormalize(x[0])
    out[:, 3:7] /= out[:, 3:7].norm(dim=-1, keepdim=True)
    return out


@pytest.mark.parametrize(("has_text", "has_target"),
                         [(False, False), (True, False), (False, True), (True, True)])
def test_unit_guidance_is_the_plain_conditional_sample(sampler, has_text, has_target):
    prefix, text, target = _inputs(1)
    with torch.inference_mode():
        got = sampler(prefix, text, target, has_text, has_target, 9, 1.0, 1.0)
        want = _reference_ddim(sampler, prefix, text, target, has_text, has_target, 9)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_zero_guidance_is_the_unconditional_sample_and_weights_act_independently(sampler):
    prefix, text, target = _inputs(2)
    with torch.inference_mode():
        uncond = sampler(prefix, text, target, False, False, 4, 2.5, 1.5)
        zero = sampler(prefix, text, target, True, True, 4, 0.0, 0.0)
        text_only = sampler(prefix, text, target, True, False, 4, 2.0, 7.0)
        text_w0_target = sampler(prefix, text, target, True, True, 4, 2.0, 0.0)
        guided = sampler(prefix, text, target, True, True, 4, 2.0, 1.5)
    torch.testing.assert_close(zero, uncond, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(text_w0_target, text_only, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(guided, text_only, atol=1e-4)


@pytest.mark.parametrize(("has_text", "has_target"),
                         [(False, False), (True, False), (False, True), (True, True)])
def test_static_sampler_equals_the_dynamic_one(sampler, has_text, has_target):
    prefix, text, target = _inputs(4)
    """The guidance as data (the branches a command needs, their masks and mix weights)
    gives the nested guidance of the dynamic sampler, for every flag combination."""
    from rbfm_sdk.exporters.onnx import guidance_branches

    static = StaticPlannerSampler(sampler)
    noise = torch.from_numpy(seeded_normal_np(TINY_PLANNER.chunk_len * 36, 12)).view(-1, 36)
    branches = guidance_branches(has_text, has_target, 2.5, 1.5)
    assert len(branches[0]) == 1 + has_text + has_target
    with torch.inference_mode():
        want = sampler(prefix, text, target, has_text, has_target, 12, 2.5, 1.5)
        got = static(prefix, text, target, *(torch.from_numpy(b) for b in branches), noise)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_planner_config_round_trip_and_validation():
    cfg = PlannerConfig.paper()
    assert (cfg.n_layers, cfg.d_model) == (8, 512)
    assert PlannerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="d_model = 100: must be divisible by n_heads = 8"):
        PlannerConfig(d_model=100, n_heads=8)
    with pytest.raises(Exception, match="unknown key.*n_layer"):
        PlannerConfig.from_dict({"n_layer": 3})


# ------------------------------------------------------------------ tracker


def test_rope_preserves_norm_and_encodes_relative_position():
    cos, sin = rope_tables(16, 8)
    q, k = torch.randn(8), torch.randn(8)

    def at(v, pos):
        return apply_rope(v.view(1, 1, 1, 8), cos[pos:pos + 1], sin[pos:pos + 1]).flatten()

    torch.testing.assert_close(at(q, 5).norm(), q.norm())
    torch.testing.assert_close(at(q, 7) @ at(k, 4), at(q, 10) @ at(k, 7))


def test_causal_attention_never_looks_ahead():
    torch.manual_seed(0)
    attn = Attention(16, 4, bias=False)
    cos, sin = rope_tables(6, 4)
    x = torch.randn(1, 6, 16)
    y = attn(x, x, None, cos, sin, True)
    x2 = x.clone()
    x2[:, 4] += 1.0
    y2 = attn(x2, x2, None, cos, sin, True)
    torch.testing.assert_close(y[:, :4], y2[:, :4])
    assert not torch.allclose(y[:, 4:], y2[:, 4:])


def test_tracker_shapes_query_sees_all_history_and_goals():
    torch.manual_seed(0)
    net = build_tracker(TINY_TRACKER)
    obs = TINY_TRACKER.obs
    p = torch.randn(2, obs.history_len, obs.proprio_dim)
    a = torch.randn(2, obs.history_len - 1, obs.n_joints)
    g = torch.randn(2, obs.n_goals, obs.goal_dim)
    out = net(p, a, g)
    assert out.shape == (2, obs.n_joints)
    for changed in ((p.clone().index_fill_(1, torch.tensor([0]), 2.0), a, g),
                    (p, a.clone().index_fill_(1, torch.tensor([0]), 2.0), g),
                    (p, a, g.clone().index_fill_(1, torch.tensor([obs.n_goals - 1]), 2.0))):
        assert not torch.allclose(net(*changed), out)
    tokens = net.goal_norm(net.goal_mlp(torch.cat(
        [g, net.offset_features.expand(2, -1, -1)], dim=-1)))
    torch.testing.assert_close(tokens.pow(2).mean(-1), torch.ones(2, obs.n_goals), rtol=1e-4,
                               atol=1e-4)
    assert TrackerConfig.from_dict(TINY_TRACKER.to_dict()) == TINY_TRACKER


# ------------------------------------------------------------------ observation


def _state(robot, rng, quat=(1.0, 0.0, 0.0, 0.0)) -> RobotState:
    n = robot.n_joints
    return RobotState(
        timestamp_s=0.0, q_rad=robot.default_q + rng.normal(scale=0.1, size=n),
        dq_rad_s=rng.normal(size=n), tau_est_nm=np.zeros(n), imu_quat_wxyz=np.array(quat),
        gyro_rad_s=rng.normal(size=3), accel_m_s2=np.zeros(3), motor_temp_c=np.zeros(n))


def _root(pos, yaw) -> RootPose:
    return RootPose(pos_m=np.asarray(pos, float), quat_wxyz=from_yaw(yaw),
                    lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3), ground_truth=True)


def test_goal_features_identity_and_yaw_invariance(robot):
    rng = np.random.default_rng(0)
    n = robot.n_joints
    out = np.zeros((1, 9 + n))
    root = _root([1.0, 2.0, 0.8], 0.7)
    same = np.concatenate([root.pos_m, root.quat_wxyz, robot.default_q])[None]
    goal_features(same, root.pos_m, root.quat_wxyz, robot.default_q, out)
    np.testing.assert_allclose(out[0, :9], [0, 0, 0, 1, 0, 0, 0, 1, 0], atol=1e-12)
    goals = np.concatenate([rng.normal(size=(5, 3)), rng.normal(size=(5, 4)),
                            rng.normal(size=(5, n))], axis=1)
    goals[:, 3:7] /= np.linalg.norm(goals[:, 3:7], axis=1, keepdims=True)
    a, b = np.zeros((5, 9 + n)), np.zeros((5, 9 + n))
    goal_features(goals, root.pos_m, root.quat_wxyz, robot.default_q, a)
    spin, shift = from_yaw(1.3), np.array([3.0, -1.0, 0.0])  # move the whole world
    moved = goals.copy()
    moved[:, 0:3] = rotate(spin, goals[:, 0:3]) + shift
    moved[:, 3:7] = mul(spin, goals[:, 3:7])
    root2 = _root(rotate(spin, root.pos_m) + shift, 0.7 + 1.3)
    goal_features(moved, root2.pos_m, root2.quat_wxyz, robot.default_q, b)
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_observation_builder_history_order_and_terms(robot):
    rng = np.random.default_rng(1)
    spec = ObsSpec(history_len=3)
    obs = ObservationBuilder(spec, robot.default_q, np.full(robot.n_joints, 0.25))
    first = _state(robot, rng)
    obs.reset(first)
    np.testing.assert_allclose(obs.actions, np.tile((first.q_rad - robot.default_q) / 0.25,
                                                    (2, 1)), rtol=1e-6)
    goals = np.tile(np.concatenate([[0, 0, 0.8, 1, 0, 0, 0], robot.default_q]), (6, 1))
    states = [_state(robot, rng, quat=from_yaw(0.2 * i)) for i in range(3)]
    for i, s in enumerate(states):
        obs.observe(s, _root([0, 0, 0.8], 0.0), goals)
        obs.record_action(np.full(robot.n_joints, float(i)))
    n = robot.n_joints
    for row, s in zip(obs.proprio, states, strict=True):  # oldest first
        np.testing.assert_allclose(row[:n], s.q_rad - robot.default_q, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(row[n:2 * n], 0.05 * s.dq_rad_s, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(row[2 * n:2 * n + 3], [0, 0, -1], atol=1e-6)  # yaw only
        np.testing.assert_allclose(row[2 * n + 3:], 0.25 * s.gyro_rad_s, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(obs.actions[:, 0], [1.0, 2.0])
    with pytest.raises(ValueError, match=r"goals_w shape \(2, 36\)"):
        obs.observe(first, _root([0, 0, 0.8], 0.0), goals[:2])
    with pytest.raises(ValueError, match="proprio term 'joint_acc' unknown"):
        ObsSpec.from_dict({"proprio": [{"name": "joint_acc"}]})


def test_model_tracker_applies_action_semantics(robot):
    torch.manual_seed(0)
    net = build_tracker(TINY_TRACKER)
    scale = np.full(robot.n_joints, 0.25)
    tracker = ModelTracker(torch_step_fn(net),
                           ObservationBuilder(TINY_TRACKER.obs, robot.default_q, scale),
                           kp_nm_per_rad=robot.kp, kd_nm_s_per_rad=robot.kd)
    rng = np.random.default_rng(2)
    state, root = _state(robot, rng), _root([0, 0, 0.8], 0.0)
    goals = np.tile(np.concatenate([[0, 0, 0.8, 1, 0, 0, 0], robot.default_q]), (6, 1))
    tracker.reset(state, root)
    q = tracker.act(state, root, goals)
    obs = tracker.observation
    hold = (state.q_rad - robot.default_q) / 0.25  # reset filled the action history with it
    before = np.tile(hold, (TINY_TRACKER.obs.history_len - 1, 1)).astype(np.float32)
    with torch.inference_mode():
        a = net(*(torch.from_numpy(x)[None] for x in (obs.proprio, before, obs.goals)))[0]
    np.testing.assert_allclose(q, robot.default_q + 0.25 * a.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(obs.actions[-1], a.numpy(), rtol=1e-6)
    np.testing.assert_allclose(obs.actions[0], hold, rtol=1e-5)
    assert tracker.goal_offsets == TINY_TRACKER.obs.goal_offsets


def _ff_trackers(robot):
    """(with the inverse-dynamics feed-forward, plain) trackers on one network."""
    from dataclasses import replace

    from rbfm_sdk.dynamics import ReferenceDynamics

    spec = replace(TINY_TRACKER.obs, feedforward="inverse_dynamics")
    cfg = replace(TINY_TRACKER, obs=spec)
    torch.manual_seed(0)
    net = build_tracker(cfg)
    scale = np.full(robot.n_joints, 0.25)
    with pytest.raises(ValueError, match="pass dynamics=ReferenceDynamics"):
        ModelTracker(torch_step_fn(net), ObservationBuilder(spec, robot.default_q, scale),
                     kp_nm_per_rad=robot.kp, kd_nm_s_per_rad=robot.kd)
    with_ff = ModelTracker(torch_step_fn(net), ObservationBuilder(spec, robot.default_q, scale),
                           kp_nm_per_rad=robot.kp, kd_nm_s_per_rad=robot.kd,
                           dynamics=ReferenceDynamics(robot))
    plain = ModelTracker(torch_step_fn(net),
                         ObservationBuilder(TINY_TRACKER.obs, robot.default_q, scale),
                         kp_nm_per_rad=robot.kp, kd_nm_s_per_rad=robot.kd)
    assert with_ff.goal_offsets == (0, *TINY_TRACKER.obs.goal_offsets)
    return with_ff, plain


def _ff_offset(robot, frames) -> np.ndarray:
    """``q_ff − q_plain`` for reference frames at the feed-forward tracker's offsets: the
    same network inputs (goals at the plain tracker's offsets), the feed-forward alone."""
    with_ff, plain = _ff_trackers(robot)
    rng = np.random.default_rng(3)
    state, root = _state(robot, rng), _root([0, 0, 0.8], 0.0)
    for t in (with_ff, plain):
        t.reset(state, root)
    return with_ff.act(state, root, frames) - plain.act(state, root, frames[1:])


def test_model_tracker_feedforward_is_the_static_gravity_load_when_standing(robot):
    """Standing still (every reference frame the same stand pose), computed here from the
    bare MuJoCo model: the waist and arm joints carry their gravity torque exactly (no foot
    Jacobian reaches them), and the leg torques together with some pair of foot wrenches
    balance gravity on every degree of freedom, the wrenches carrying the robot's weight
    about evenly (the stand pose is left-right symmetric)."""
    import mujoco

    from rbfm_sdk.g1_model import build_model

    stand = np.concatenate([[0, 0, 0.7842, 1, 0, 0, 0], robot.default_q])
    offsets = (0, *TINY_TRACKER.obs.goal_offsets)
    tau = _ff_offset(robot, np.tile(stand, (len(offsets), 1))) * robot.kp
    m = build_model(robot)
    d = mujoco.MjData(m)
    d.qpos[:] = stand
    mujoco.mj_forward(m, d)  # qvel = 0: qfrc_bias is the gravity load alone
    gravity = d.qfrc_bias.copy()
    np.testing.assert_allclose(tau[12:], gravity[6 + 12:], atol=1e-3)
    jac = []
    for name in ("left_ankle_roll_link", "right_ankle_roll_link"):
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        body = m.body(name).id
        point = d.xpos[body].copy()
        mujoco.mj_jac(m, d, jp, jr, point, body)
        jac += [jp, jr]
    jc = np.concatenate(jac)  # (12, nv): the feet's wrenches act through J^T
    applied = np.concatenate([np.zeros(6), tau])
    lam, *_ = np.linalg.lstsq(jc.T, gravity - applied, rcond=None)
    np.testing.assert_allclose(jc.T @ lam + applied, gravity, atol=1e-3)
    weight = sum(m.body_mass) * -m.opt.gravity[2]
    assert lam[2] + lam[8] == pytest.approx(weight, rel=1e-4)
    assert 0.4 * weight < lam[2] < 0.6 * weight  # a symmetric stand: both feet carry it
    assert np.abs(tau).max() > 1.0  # standing needs torque: the offset is not nothing


def test_model_tracker_feedforward_uses_ticks_0_1_2_of_a_moving_reference(robot):
    """A reference moving every tick: the offset is ``tau / kp`` of the inverse dynamics of
    exactly the frames at ticks 0, 1, 2 (a separate ReferenceDynamics), in that order."""
    from rbfm_sdk.dynamics import ReferenceDynamics

    offsets = np.array((0, *TINY_TRACKER.obs.goal_offsets))

    def ref(o):
        q = robot.default_q + 0.1 * np.sin(0.4 * o + 0.7 * np.arange(robot.n_joints))
        return np.concatenate([[0.01 * o, 0, 0.7842], from_yaw(0.02 * o), q])

    frames = np.stack([ref(o) for o in offsets])
    want = ReferenceDynamics(robot).frame(np.stack([ref(0), ref(1), ref(2)])).tau_nm / robot.kp
    np.testing.assert_allclose(_ff_offset(robot, frames), want, atol=1e-5)
    wrong = ReferenceDynamics(robot).frame(np.stack([ref(1), ref(2), ref(3)])).tau_nm / robot.kp
    assert np.abs(want - wrong).max() > 1e-3  # the ticks matter
