"""The BFM distilled from a universal motion tracker (TWIST2) by DAgger in the emulator.

:mod:`rbfm_sdk.training.tracker_bc` distils a privileged *walking* teacher; this recipe
distils a reference-driven RL policy run through the SDK's own
:class:`~rbfm_sdk.policies.reference_tracker.SpecTracker` (TWIST2's spec,
``rbfm_sdk/policies/specs/twist2.yaml``; the same observation code the loop runs), so the
student learns whole-body tracking of arbitrary motion, not only what the synthetic corpus
holds.

* **Rollouts** are physics rollouts in the lockstep MuJoCo emulator over a mix of motion
  sources (:class:`MotionSource`: TWIST2's example motions minus the held-out ones, the
  synthetic corpus, the expert-recorded corpus), each episode a random ``episode_s`` window
  of a motion started at its frame and velocity (:func:`tracker_bc.start_at_reference`),
  with tracker_bc's domain randomisation (friction, link masses, PD gains, command latency)
  and a push on ``push_prob`` of the episodes. A tick is executed by the teacher with
  probability ``beta`` (decaying over ``beta_decay_iterations``) and by the student
  otherwise; every visited state is labelled.
* **Labels live in the student's action space.** The student is the bundle's BFM with its
  observation spec *and its PD gains* (so a candidate bundle runs in the unchanged runtime,
  gait blend and supervisor): its target is ``default_q + action_scale·a + ff`` with
  ``ff = tau_ff/kp_s`` under ``feedforward = "inverse_dynamics"`` and 0 under ``"none"``.
  The teacher's target ``q_t`` is for *its* gains (TWIST2: kp 100/150/40/4, softer than
  the bundle's 350/300/200/40), so it is first mapped to the student's gains by matching
  the PD torque at the labelled state, ``kp_s(q_s − q) − kd_s·dq = kp_t(q_t − q) − kd_t·dq``
  (:func:`student_target`), clamped into the joint limits; the label is then that target
  minus the student's feed-forward, in raw action units (:func:`distill_label`). Executing
  the teacher's ``q_t`` under the student's stiffer gains instead over-drives every joint
  by ``kp_s/kp_t`` (3.5× on the hips). By default the student's spec is changed to
  ``feedforward = "none"`` (:func:`train_distill`): the demo's inverse-dynamics
  feed-forward, small on the synthetic corpus (≤ 0.22 rad), is 0.3-0.6 rad (median tick)
  and up to 10 rad on the ankles of TWIST2's retargeted human walks — a model-based term
  that the teacher's labels would have to cancel, and that slams the ankles into their
  limits whenever the student does not.
* **Training** fine-tunes the tracker it is given (by default the demo bundle's,
  ``rbfm_sdk/bundles/demo``) with a fixed number of minibatch steps per iteration drawn
  uniformly from the aggregated data (the newest ``max_shards`` iterations), so an
  iteration's cost does not grow with the data.
* **Resumable:** each iteration writes ``tracker.pt`` (and a copy ``tracker_itNNN.pt``),
  its rollouts as ``data_NNN.npz``, ``state.json`` (the next iteration, the optimiser's
  state in ``optim.pt``) and a row of ``curve.csv``; a second call continues from them.
"""

from __future__ import annotations

import csv
import json
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.falls import is_fallen
from rbfm_sdk.hal.types import JointCommand, RobotState
from rbfm_sdk.models.observation import FEEDFORWARD_OFFSETS, ObservationBuilder
from rbfm_sdk.motion import JOINTS
from rbfm_sdk.training.tracker_bc import (
    EARLY_STOP_HEIGHT_M,
    _reference_dynamics,
    _Rows,
    cached_emulator,
    random_push,
    reference_window,
    start_at_reference,
)

DEFAULT_INIT = Path(__file__).resolve().parents[1] / "bundles" / "demo"  # the shipped bundle


@dataclass(frozen=True, kw_only=True)
class DistillConfig:
    iterations: int = 40
    episodes_per_iteration: int = 12
    episode_s: float = 8.0
    beta0: float = 1.0  # teacher execution probability at iteration 0
    beta_min: float = 0.0
    beta_decay_iterations: int = 10  # linear decay from beta0 to beta_min over these
    push_prob: float = 0.5
    push_force_n: float = 100.0
    friction_range: tuple[float, float] = (0.6, 1.2)
    mass_scale_range: tuple[float, float] = (0.9, 1.1)
    gain_scale_range: tuple[float, float] = (0.9, 1.1)
    max_command_latency_s: float = 0.01
    steps_per_iteration: int = 500  # minibatch steps per iteration
    batch_size: int = 256
    lr: float = 1e-3
    max_shards: int = 30  # iterations of data kept for training (the newest)
    seed: int = 0


@dataclass(frozen=True)
class MotionSource:
    """A named set of reference motions ``(T, 36)`` drawn with relative ``weight``."""

    name: str
    motions: list[np.ndarray] = field(repr=False)
    weight: float = 1.0


@dataclass
class DistillEpisode:
    proprio: np.ndarray
    actions: np.ndarray
    goals: np.ndarray
    labels: np.ndarray
    source: str
    fell: bool
    joint_err_rad: float
    teacher_share: float  # ticks executed by the teacher


def student_target(q_teacher: np.ndarray, q: np.ndarray, dq: np.ndarray, kp_t: np.ndarray,
                   kd_t: np.ndarray, kp_s: np.ndarray, kd_s: np.ndarray) -> np.ndarray:
    """The target under the student's gains ``(kp_s, kd_s)`` whose PD torque at joint state
    ``(q, dq)`` equals the teacher's target ``q_teacher`` under its gains ``(kp_t, kd_t)``."""
    return q + kp_t / kp_s * (q_teacher - q) + (kd_s - kd_t) / kp_s * dq


def distill_label(builder: ObservationBuilder, q_teacher: np.ndarray, state: RobotState,
                  teacher_gains: tuple[np.ndarray, np.ndarray],
                  student_gains: tuple[np.ndarray, np.ndarray], ff_rad: np.ndarray,
                  q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """The student's raw action for the teacher's target ``q_teacher`` at ``state``: the
    torque-matched target (:func:`student_target`) clamped into ``[q_min, q_max]``, minus
    the student's feed-forward ``ff_rad`` (``tau_ff / kp_s``), over the action scale."""
    q_s = student_target(q_teacher, state.q_rad, state.dq_rad_s, *teacher_gains, *student_gains)
    return builder.hold_action(np.clip(q_s, q_min, q_max) - ff_rad)


class TeacherPolicy:
    """The teacher: a :class:`SpecTracker` (e.g. TWIST2) fed the reference window it asks
    for, on the emulator's state (its ground-truth root)."""

    def __init__(self, tracker) -> None:
        self.tracker = tracker
        self.gains = (np.asarray(tracker.kp_nm_per_rad, dtype=np.float64),
                      np.asarray(tracker.kd_nm_s_per_rad, dtype=np.float64))

    @classmethod
    def load(cls, robot: RobotConfig, spec: str = "twist2",
             model: str | Path | None = None) -> TeacherPolicy:
        from rbfm_sdk.policies.reference_tracker import SpecTracker

        return cls(SpecTracker.load(spec, robot, model))

    def reset(self, state: RobotState) -> None:
        self.tracker.reset(state, state.root)

    def target(self, state: RobotState, ref: np.ndarray, k: int) -> np.ndarray:
        goals = reference_window(ref, k, self.tracker.goal_offsets)
        return np.array(self.tracker.act(state, state.root, goals), dtype=np.float64)


def run_distill_episode(robot: RobotConfig, ref: np.ndarray, spec, teacher: TeacherPolicy, *,
                        student=None, beta: float = 1.0, rng: np.random.Generator,
                        cfg: DistillConfig, push: bool, source: str = "",
                        ) -> DistillEpisode:
    """Roll out reference ``ref`` ``(T, 36)`` (already cut to the episode's window) and
    label every visited state with the teacher's action in the student's action space.
    ``student``: ``(proprio, actions, goals) -> raw action`` or None (teacher only)."""
    ref = ref.copy()  # a corpus frame at a limit in float32 is outside it in float64
    ref[:, JOINTS] = np.clip(ref[:, JOINTS], robot.q_min, robot.q_max)
    backend, friction, mass = cached_emulator(
        robot, float(rng.uniform(0.0, cfg.max_command_latency_s)))
    n_ticks = min(len(ref), int(cfg.episode_s * spec.fps))
    builder = ObservationBuilder(spec, robot.default_q, np.full(robot.n_joints,
                                                                spec.action_scale))
    rows = _Rows(n_ticks, builder)
    gain = float(rng.uniform(*cfg.gain_scale_range))
    kp_s, kd_s = robot.kp, robot.kd
    push_tick = int(rng.integers(25, max(26, n_ticks - 50))) if push else -1
    m = backend.model
    m.geom_friction[:, 0] = friction * rng.uniform(*cfg.friction_range)
    m.body_mass[:] = mass
    m.body_mass[1:] *= rng.uniform(*cfg.mass_scale_range, size=m.nbody - 1)
    start_at_reference(backend, ref)
    dynamics = _reference_dynamics(robot)
    state = backend.read_state()
    builder.reset(state)
    teacher.reset(state)
    fell, err_sum, by_teacher, k = False, 0.0, 0, 0
    for k in range(n_ticks):
        if k == push_tick:
            random_push(backend, rng, cfg.push_force_n)
        builder.observe(state, state.root, reference_window(ref, k, spec.goal_offsets))
        ff = np.zeros(robot.n_joints)
        if spec.feedforward == "inverse_dynamics":
            ff = dynamics.frame(reference_window(ref, k, FEEDFORWARD_OFFSETS)).tau_nm / kp_s
        q_t = teacher.target(state, ref, k)
        label = distill_label(builder, q_t, state, teacher.gains, (kp_s, kd_s), ff,
                              robot.q_min, robot.q_max)
        rows.add(builder, label)
        act = label
        if student is not None and rng.random() >= beta:
            act = student(builder.proprio, builder.actions, builder.goals)
        else:
            by_teacher += 1
        builder.record_action(act)
        q_cmd = np.clip(builder.default_q + builder.action_scale * act + ff, robot.q_min,
                        robot.q_max)
        backend.write_command(JointCommand.position(robot, q_cmd, kp=kp_s * gain,
                                                    kd=kd_s * gain))
        backend.advance(1.0 / spec.fps)
        state = backend.read_state()
        err_sum += float(np.abs(state.q_rad - ref[min(k + 1, len(ref) - 1), JOINTS]).mean())
        if is_fallen(state.root.pos_m[2], EARLY_STOP_HEIGHT_M):
            fell = True
            break
    e = rows.episode(fell, err_sum / max(1, k + 1))
    return DistillEpisode(e.proprio, e.actions, e.goals, e.labels, source, fell,
                          e.joint_err_rad, by_teacher / max(1, k + 1))


def draw_window(sources: list[MotionSource], rng: np.random.Generator,
                n_ticks: int) -> tuple[str, np.ndarray]:
    """A source by weight, a motion of it uniformly, and a random ``n_ticks`` window of it."""
    w = np.array([s.weight for s in sources], dtype=np.float64)
    src = sources[int(rng.choice(len(sources), p=w / w.sum()))]
    ref = src.motions[int(rng.integers(len(src.motions)))]
    start = int(rng.integers(0, max(1, len(ref) - n_ticks + 1)))
    return src.name, ref[start:start + n_ticks]


def beta_at(cfg: DistillConfig, it: int) -> float:
    frac = min(1.0, it / max(1, cfg.beta_decay_iterations))
    return cfg.beta0 + (cfg.beta_min - cfg.beta0) * frac


def train_distill(robot: RobotConfig, sources: list[MotionSource], teacher: TeacherPolicy,
                  out_dir: str | Path, *, cfg: DistillConfig | None = None,
                  init: str | Path | None = DEFAULT_INIT, resume: bool = True,
                  feedforward: str | None = "none", progress=print) -> Path:
    """DAgger from ``teacher`` over ``sources`` into the tracker of ``init`` (a bundle or a
    checkpoint; None: fresh demo-size weights), its observation spec's ``feedforward`` set
    to ``feedforward`` (None: kept as ``init`` has it); see the module docstring. Returns
    the checkpoint path."""
    import torch

    from rbfm_sdk.models.checkpoint import load_tracker_checkpoint, save_checkpoint
    from rbfm_sdk.models.configs import TrackerConfig
    from rbfm_sdk.models.tracker import build_tracker

    cfg = cfg or DistillConfig()
    torch.set_num_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, state_path, optim_path = out / "tracker.pt", out / "state.json", out / "optim.pt"
    start = 0
    if resume and ckpt.exists() and state_path.exists():
        tracker_cfg, net = load_tracker_checkpoint(ckpt)
        start = int(json.loads(state_path.read_text())["next_iteration"])
        progress(f"resuming at iteration {start} from {ckpt}")
    elif init is not None:
        tracker_cfg, net = load_tracker_checkpoint(init)
        progress(f"fine-tuning the tracker of {init}")
    else:
        tracker_cfg = TrackerConfig.demo()
        net = build_tracker(tracker_cfg)
    if not start and feedforward is not None and feedforward != tracker_cfg.obs.feedforward:
        tracker_cfg = replace(tracker_cfg, obs=replace(tracker_cfg.obs, feedforward=feedforward))
        progress(f"student feed-forward: {feedforward}")
    spec = tracker_cfg.obs
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    if start and optim_path.exists():
        opt.load_state_dict(torch.load(optim_path, weights_only=True))
    torch.manual_seed(cfg.seed + start)

    def student(p, a, g):
        with torch.no_grad():
            return net(torch.from_numpy(p)[None], torch.from_numpy(a)[None],
                       torch.from_numpy(g)[None])[0].double().numpy()

    n_ticks = int(cfg.episode_s * spec.fps)
    for it in range(start, cfg.iterations):
        t0 = time.monotonic()
        rng = np.random.default_rng([cfg.seed, it])
        beta = beta_at(cfg, it)
        net.eval()
        new = []
        for _ in range(cfg.episodes_per_iteration):
            name, ref = draw_window(sources, rng, n_ticks)
            new.append(run_distill_episode(robot, ref, spec, teacher, student=student,
                                           beta=beta, rng=rng, cfg=cfg,
                                           push=bool(rng.random() < cfg.push_prob),
                                           source=name))
        t_roll = time.monotonic() - t0
        _save_shard(out, it, new)
        loss = _fit(net, opt, _load_shards(out, it, cfg.max_shards), cfg, rng)
        save_checkpoint(ckpt, "tracker", tracker_cfg, net,
                        extra={"iteration": it, "recipe": "dagger-distill-spec-teacher",
                               "distill_config": asdict(cfg),
                               "kp_nm_per_rad": robot.kp.tolist(),
                               "kd_nm_s_per_rad": robot.kd.tolist()})
        shutil.copyfile(ckpt, out / f"tracker_it{it:03d}.pt")
        torch.save(opt.state_dict(), optim_path)
        state_path.write_text(json.dumps({"next_iteration": it + 1}))
        row = _curve_row(it, beta, loss, new, t_roll, time.monotonic() - t0)
        _append_curve(out, row)
        progress(f"iteration {it + 1}/{cfg.iterations}: beta {beta:.2f} loss {loss:.4f} "
                 f"falls {row['rollout_fall_rate']:.0%} (student-run "
                 f"{row['student_fall_rate']}) joint err {row['joint_err_rad']:.3f} rad "
                 f"({row['seconds']:.0f} s, rollouts {t_roll:.0f} s)")
    return ckpt


def _curve_row(it: int, beta: float, loss: float, new: list[DistillEpisode], t_roll: float,
               seconds: float) -> dict:
    solo = [e for e in new if e.teacher_share < 0.5]
    return {"iteration": it, "beta": round(beta, 4), "loss": loss,
            "rollout_fall_rate": float(np.mean([e.fell for e in new])),
            "student_fall_rate": (round(float(np.mean([e.fell for e in solo])), 3)
                                  if solo else ""),
            "joint_err_rad": float(np.mean([e.joint_err_rad for e in new])),
            "samples": int(sum(len(e.labels) for e in new)),
            "rollout_s": round(t_roll, 1), "seconds": round(seconds, 1)}


def _save_shard(out: Path, it: int, eps: list[DistillEpisode]) -> None:
    np.savez(out / f"data_{it:03d}.npz", **{  # type: ignore[arg-type]
        k: np.concatenate([getattr(e, k) for e in eps])
        for k in ("proprio", "actions", "goals", "labels")})


def _load_shards(out: Path, it: int, keep: int) -> tuple[np.ndarray, ...]:
    parts: list[list[np.ndarray]] = [[], [], [], []]
    for j in range(max(0, it - keep + 1), it + 1):
        path = out / f"data_{j:03d}.npz"
        if not path.exists():
            continue
        with np.load(path) as z:
            for i, k in enumerate(("proprio", "actions", "goals", "labels")):
                parts[i].append(z[k])
    return tuple(np.concatenate(p) for p in parts)


def _fit(net, opt, data: tuple[np.ndarray, ...], cfg: DistillConfig, rng) -> float:
    import torch

    p, a, g, y = (torch.from_numpy(x) for x in data)
    net.train()
    losses = []
    for _ in range(cfg.steps_per_iteration):
        i = torch.from_numpy(rng.integers(0, len(y), size=min(cfg.batch_size, len(y))))
        loss = torch.nn.functional.mse_loss(net(p[i], a[i], g[i]), y[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    net.eval()
    return float(np.mean(losses[-max(1, len(losses) // 4):])) if losses else float("nan")


def _append_curve(out: Path, row: dict) -> None:
    path = out / "curve.csv"
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
