"""``rbfm-sdk inspect BUNDLE``: the manifest in human form plus a timed smoke inference on
every engine the bundle has (``--engine`` picks one): an engine whose models give a
non-finite output fails the command (exit 2, each failing engine named), as a run on that
engine would be refused (:mod:`rbfm_sdk.bundle`)."""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

HELP = "show a model bundle's manifest and smoke-test its models on every engine"
ALL = "all"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bundle", metavar="BUNDLE", help="bundle directory")
    parser.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path")
    parser.add_argument("--engine", default=ALL,
                        help="engine to smoke-test the models on (default: all, every engine "
                             "the bundle has whose runtime is installed here)")
    parser.add_argument("--runs", type=int, default=20, help="planner calls to time")
    parser.add_argument("--text", default=None,
                        help="encode this command with the real text encoder for the smoke "
                             "plan (default: a fixed unit vector, no encoder needed)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--no-smoke", action="store_true", help="only print the manifest")


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.bundle import read_manifest
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import BundleError

    robot = load_robot_config(args.robot)
    manifest = read_manifest(args.bundle, robot)
    print(format_manifest(manifest))
    if args.no_smoke:
        return 0
    import torch

    torch.set_num_threads(args.threads)
    failed, ran = [], 0
    for engine in _engines(manifest, args.engine):
        print(f"\nsmoke inference ({engine}, {args.threads} thread(s)):")
        reason = _unavailable(engine) if args.engine == ALL else None
        if reason is not None:
            print(f"  skipped: the {engine} engine is not available here ({reason})")
            continue
        try:
            lines = smoke_engine(args.bundle, robot, engine, args.runs, args.text)
        except BundleError as exc:
            if args.engine != ALL:
                raise  # the one engine asked for: its own message is the error
            failed.append(engine)
            print(f"  FAILED: {exc}")
            continue
        ran += 1
        for line in lines:
            print(f"  {line}")
    if failed:
        raise BundleError(f"bundle {args.bundle}: the smoke inference fails on engine"
                          f"{'s' if len(failed) > 1 else ''} {', '.join(failed)} (see above); "
                          f"a run on {'them' if len(failed) > 1 else 'it'} is refused")
    if not ran:
        raise BundleError(f"bundle {args.bundle}: none of its engines "
                          f"({', '.join(manifest.engines)}) is available here")
    return 0


def _engines(manifest: Any, engine: str) -> list[str]:
    """The engines to smoke-test: ``engine``, or every engine of the bundle for ``all``."""
    return list(manifest.engines) if engine == ALL else [engine]


def _unavailable(engine: str) -> str | None:
    """Why ``engine``'s runtime cannot run here (a pip line), or ``None``."""
    from rbfm_sdk.errors import BundleError
    from rbfm_sdk.exporters.base import get_format

    try:
        get_format(engine)
    except BundleError as exc:
        return str(exc)
    return None


def smoke_engine(bundle: str, robot: Any, engine: str, runs: int,
                 text: str | None) -> list[str]:
    """Load the bundle's models on ``engine`` (which smoke-tests them: a non-finite output
    is a BundleError) and time them (:func:`smoke`)."""
    from rbfm_sdk.bundle import load_bundle

    planner, tracker, manifest = load_bundle(bundle, robot, engine=engine)
    return smoke(planner, tracker, manifest, robot, runs, text, engine=engine)


def format_manifest(m: Any) -> str:
    raw = m.raw
    p, t, obs = m.planner, m.tracker, m.obs
    terms = ", ".join(f"{x.name}×{x.scale:g}" for x in obs.proprio)
    lines = [
        f"bundle          {m.path}",
        f"schema          {m.schema_version}, created {m.created_utc}",
        f"robot           {m.robot_id}, {len(m.joint_names)} joints "
        f"({m.joint_names[0]} … {m.joint_names[-1]}), {m.fps} Hz",
        f"motion          frame {p.frame_dim}, prefix {p.prefix_len}, chunk {p.chunk_len} "
        f"({raw['motion']['planner_frame']})",
        f"planner         {p.n_layers} layers, d {p.d_model}, {p.n_heads} heads, "
        f"{p.n_text_tokens} text tokens; DDIM {p.sample_steps}/{p.train_steps} steps; "
        f"CFG text {p.guidance_text:g}, target {p.guidance_target:g}",
        f"  normalisation std range [{m.state_std.min():.3g}, {m.state_std.max():.3g}]",
        f"tracker         {t.n_layers} layers, d {t.d_model}, {t.n_heads} heads, "
        f"SwiGLU {t.ffn_hidden}; history L {obs.history_len} ({2 * obs.history_len} tokens)",
        f"  proprio       {obs.proprio_dim}-d: {terms}",
        f"  goals         offsets {list(obs.goal_offsets)} ticks, {obs.goal_dim}-d "
        f"({obs.goal_frame}: {obs.goal_features})",
        f"action          {raw['action']['semantics']}",
        f"  action_scale  [{m.action_scale.min():g}, {m.action_scale.max():g}]; "
        f"kp [{m.kp_nm_per_rad.min():g}, {m.kp_nm_per_rad.max():g}] N·m/rad; "
        f"kd [{m.kd_nm_s_per_rad.min():g}, {m.kd_nm_s_per_rad.max():g}] N·m·s/rad",
        f"text encoder    {m.text_encoder['name']} ({m.text_encoder['dim']}-d, pip "
        f"{m.text_encoder['package']})",
        f"  licence       {m.text_encoder['licence_note']}",
    ]
    if m.locomotion_expert is not None:
        e, b = m.locomotion_expert, m.locomotion_expert.blend
        lines.append(f"locomotion      {e.policy} (model sha256 {e.model_sha256[:16]}) takes over "
                     f"above {b['walk_on_m_s']} m/s or {b['turn_on_rad_s']} rad/s of planned "
                     f"twist, fade {b['fade_s']} s")
    lines += [
        "files",
    ]
    for name, entry in m.files.items():
        lines.append(f"  {name:<14} {entry['bytes'] / 1e6:8.2f} MB  sha256 {entry['sha256'][:16]}")
    lines.append("engines         " + ", ".join(
        f"{k} ({v['planner']}, {v['tracker']})" for k, v in m.engines.items()))
    lines.append("parity          " + ", ".join(
        f"{k} {v:.1e}" for k, v in raw["parity"]["max_relative_error"].items()))
    lines.append("versions        " + ", ".join(f"{k} {v}" for k, v in raw["versions"].items()))
    return "\n".join(lines)


def smoke(planner: Any, tracker: Any, m: Any, robot: Any, runs: int,
          text: str | None, engine: str = "torchscript") -> list[str]:
    """Time the planner on a standing prefix and the tracker on standing goals; a
    non-finite output of either (the planner's is refused by the planner itself) is a
    :class:`~rbfm_sdk.errors.BundleError` naming the model and ``engine``."""
    from rbfm_sdk.errors import BundleError, PlannerError
    from rbfm_sdk.hal.types import RobotState, RootPose

    n = robot.n_joints
    stand = np.concatenate([[0.0, 0.0, robot.initial_root_pos_m[2], 1.0, 0.0, 0.0, 0.0],
                            robot.default_q])
    prefix = np.tile(stand, (planner.prefix_len, 1))
    if text is None:
        emb = np.full(planner.text_dim, 1.0 / np.sqrt(planner.text_dim))
    else:
        from rbfm_sdk.text import MiniLMTextEncoder

        emb = MiniLMTextEncoder().encode(text)
    plan_s, chunk = [], None
    for i in range(max(1, runs)):
        t0 = time.perf_counter()
        try:
            chunk = planner.plan(prefix, emb, np.array([1.0, 0.0, 0.0]), seed=i)
        except PlannerError as exc:
            raise BundleError(f"bundle {m.path}: planner on engine {engine!r}, timed smoke "
                              f"plan {i}: {exc}") from None
        plan_s.append(time.perf_counter() - t0)
    assert chunk is not None
    qn = np.linalg.norm(chunk[:, 3:7], axis=1)
    state = RobotState(
        timestamp_s=0.0, q_rad=robot.default_q.copy(), dq_rad_s=np.zeros(n),
        tau_est_nm=np.zeros(n), imu_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        gyro_rad_s=np.zeros(3), accel_m_s2=np.array([0.0, 0.0, 9.81]),
        motor_temp_c=np.full(n, 30.0))
    root = RootPose(pos_m=stand[0:3].copy(), quat_wxyz=stand[3:7].copy(),
                    lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3), ground_truth=True)
    goals = np.tile(stand, (len(tracker.goal_offsets), 1))
    tracker.reset(state, root)
    act_s, q = [], robot.default_q
    for _ in range(max(1, runs) * 25):
        t0 = time.perf_counter()
        q = tracker.act(state, root, goals)
        act_s.append(time.perf_counter() - t0)
        if not np.all(np.isfinite(q)):
            raise BundleError(f"bundle {m.path}: tracker on engine {engine!r}, timed smoke "
                              f"step {len(act_s)}: output q_target has "
                              f"{int(np.sum(~np.isfinite(q)))} non-finite values")
    return [
        f"planner chunk  p50 {_ms(plan_s, 50)} ms  p99 {_ms(plan_s, 99)} ms over {len(plan_s)} "
        f"calls; output {chunk.shape}, finite {bool(np.all(np.isfinite(chunk)))}, "
        f"|quat| in [{qn.min():.6f}, {qn.max():.6f}]",
        f"tracker step   p50 {_ms(act_s, 50)} ms  p99 {_ms(act_s, 99)} ms over {len(act_s)} "
        f"calls; max |q_target - default_q| {np.max(np.abs(q - robot.default_q)):.3f} rad",
    ]


def _ms(samples: list[float], pct: float) -> str:
    return f"{np.percentile(samples, pct) * 1e3:.3f}"
