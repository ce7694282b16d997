"""Demo tracker training in the project's MuJoCo emulator: DAgger from a privileged teacher.

The paper's BFM is trained with PPO on 100 M frames on 64 GPUs (appendix "Additional
Details"); two CPU cores cannot do that. This recipe instead distils a **privileged balance
teacher** into the BFM architecture (:mod:`rbfm_sdk.models.tracker`) by DAgger:

* the teacher sends the reference joints plus a centre-of-mass feedback on ankles and hips
  (ankle strategy + hip strategy) computed from the emulator's full state (whole-body CoM and
  its velocity, support polygon) — information the robot does not have;
* the student sees only what the deployed tracker sees (proprioception, its own action
  history, the goal frames); rollouts are executed by the teacher with probability ``beta``
  (decaying per iteration) and by the student otherwise, and every visited state is labelled
  with the teacher's action;
* domain randomisation per episode: floor friction, link masses, PD gains, command latency;
  random pushes (``push_force_n`` for 0.1 s on torso or pelvis, the paper's perturbation).

No assistance survives into deployment: the student runs alone, with no gantry or band.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.hal.types import JointCommand
from rbfm_sdk.motion import JOINTS, ROOT_POS, ROOT_QUAT

PUSH_BODIES = ("torso_link", "pelvis")
EARLY_STOP_HEIGHT_M = 0.5  # end a rollout early: the pelvis is this low only when falling


@dataclass(frozen=True, kw_only=True)
class BalanceGains:
    """Teacher feedback ``u = com_kp·e + com_kd·v``: ``e`` is the whole-body CoM relative to
    the support centre (feet midpoint + ``support_offset_x_m`` forward; m, heading frame),
    ``v`` the CoM velocity (m/s). ``u`` is added to both ankle pitches (x) and rolls (y), and
    ``−hip_ratio·u`` to the hip pitches (ankle + hip strategy). Tuned in the emulator on the
    standing pose: 100 N / 0.1 s pushes (8 directions × torso/pelvis) fell 7/16 with plain
    PD and 0/16 with this feedback. (Regulating toward the *reference* pose's CoM instead was
    tried and fell more: stiff-PD sag moves the real CoM away from the reference's.)"""

    com_kp: float = 4.0
    com_kd: float = 1.5
    hip_ratio: float = 2.0
    support_offset_x_m: float = 0.03  # sole centre ahead of the ankle (soles −0.055…+0.125)


class BalanceTeacher:
    """Privileged teacher over a connected :class:`~rbfm_sdk.hal.mujoco_backend.MujocoBackend`."""

    def __init__(self, robot: RobotConfig, backend, gains: BalanceGains | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.robot, self.backend, self.g = robot, backend, gains or BalanceGains()
        m = backend.model
        self._feet = [m.body(f"{s}_ankle_roll_link").id for s in ("left", "right")]
        self._jac = np.zeros((3, m.nv))
        idx = robot.joint_index
        self._ankle_pitch = [idx("left_ankle_pitch_joint"), idx("right_ankle_pitch_joint")]
        self._ankle_roll = [idx("left_ankle_roll_joint"), idx("right_ankle_roll_joint")]
        self._hip_pitch = [idx("left_hip_pitch_joint"), idx("right_hip_pitch_joint")]

    def target(self, frame_ref: np.ndarray) -> np.ndarray:
        """Joint targets ``(n,)`` for the reference frame ``(36,)``, clamped into the limits."""
        m, d, g = self.backend.model, self.backend.data, self.g
        e = d.subtree_com[1] - 0.5 * (d.xpos[self._feet[0]] + d.xpos[self._feet[1]])
        c, s = math.cos(_yaw(d.qpos[3:7])), math.sin(_yaw(d.qpos[3:7]))
        ex = c * e[0] + s * e[1] - g.support_offset_x_m
        ey = -s * e[0] + c * e[1]
        self._mj.mj_jacSubtreeCom(m, d, self._jac, 1)
        v = self._jac @ d.qvel
        vx, vy = c * v[0] + s * v[1], -s * v[0] + c * v[1]
        u_pitch = g.com_kp * ex + g.com_kd * vx
        u_roll = -(g.com_kp * ey + g.com_kd * vy)
        q = np.array(frame_ref[JOINTS], dtype=np.float64)
        q[self._ankle_pitch] += u_pitch
        q[self._ankle_roll] += u_roll
        q[self._hip_pitch] -= g.hip_ratio * u_pitch
        return np.clip(q, self.robot.q_min, self.robot.q_max)


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True, kw_only=True)
class TrackerBCConfig:
    iterations: int = 6
    episodes_per_iteration: int = 24
    episode_s: float = 8.0
    beta0: float = 1.0  # teacher execution probability at iteration 0, decays linearly to 0
    push_prob: float = 0.7  # per episode
    push_force_n: float = 100.0
    friction_range: tuple[float, float] = (0.6, 1.2)
    mass_scale_range: tuple[float, float] = (0.9, 1.1)
    gain_scale_range: tuple[float, float] = (0.9, 1.1)
    max_command_latency_s: float = 0.01
    epochs_per_iteration: int = 4
    batch_size: int = 512
    lr: float = 1e-3
    seed: int = 0


@dataclass
class Episode:
    """Visited observations and teacher labels of one rollout (float32 arrays)."""

    proprio: np.ndarray  # (T, L, P)
    actions: np.ndarray  # (T, L-1, n)
    goals: np.ndarray  # (T, N, G)
    labels: np.ndarray  # (T, n) teacher raw actions
    fell: bool
    joint_err_rad: float  # mean |q − q_ref| over the rollout


def reference_window(ref: np.ndarray, k: int, offsets: tuple[int, ...]) -> np.ndarray:
    """Goal frames ``(len(offsets), 36)`` at ticks ``k + offsets``, held at the last frame."""
    idx = np.minimum(k + np.asarray(offsets), len(ref) - 1)
    return ref[idx]


def run_episode(robot: RobotConfig, ref: np.ndarray, spec, *, student=None, beta: float = 1.0,
                rng: np.random.Generator, cfg: TrackerBCConfig, push: bool,
                gains: BalanceGains | None = None) -> Episode:
    """Roll out one reference ``(T, 36)`` in the emulator and label every state.

    ``student`` is a callable ``(proprio, actions, goals) -> raw action (n,)`` or None.
    """
    from rbfm_sdk.models.observation import ObservationBuilder

    backend, friction, mass = _emulator(robot, float(rng.uniform(0.0,
                                                                 cfg.max_command_latency_s)))
    n_ticks = min(len(ref), int(cfg.episode_s * spec.fps))
    builder = ObservationBuilder(spec, robot.default_q, np.full(robot.n_joints,
                                                                spec.action_scale))
    rows = _Rows(n_ticks, builder)
    gain = float(rng.uniform(*cfg.gain_scale_range))
    kp, kd = robot.kp * gain, robot.kd * gain
    push_tick = int(rng.integers(25, max(26, n_ticks - 50))) if push else -1
    fell, err_sum, k = False, 0.0, 0
    m = backend.model  # domain randomisation around the nominal values
    m.geom_friction[:, 0] = friction * rng.uniform(*cfg.friction_range)
    m.body_mass[:] = mass
    m.body_mass[1:] *= rng.uniform(*cfg.mass_scale_range, size=m.nbody - 1)
    backend.reset(ref[0, JOINTS], ref[0, ROOT_POS] + [0, 0, 0.002], ref[0, ROOT_QUAT])
    teacher = BalanceTeacher(robot, backend, gains)
    state = backend.read_state()
    builder.reset(state)
    for k in range(n_ticks):
        if k == push_tick:
            ang = rng.uniform(0, 2 * np.pi)
            force = [cfg.push_force_n * math.cos(ang), cfg.push_force_n * math.sin(ang), 0.0]
            backend.push(PUSH_BODIES[int(rng.integers(2))], force, 0.1)
        goals_w = reference_window(ref, k + 0, spec.goal_offsets)
        builder.observe(state, state.root, goals_w)
        label = builder.hold_action(teacher.target(ref[min(k + 1, len(ref) - 1)]))
        rows.add(builder, label)
        act = label
        if student is not None and rng.random() >= beta:
            act = student(builder.proprio, builder.actions, builder.goals)
        builder.record_action(act)
        q_cmd = np.clip(builder.default_q + builder.action_scale * act, robot.q_min,
                        robot.q_max)
        backend.write_command(JointCommand.position(robot, q_cmd, kp=kp, kd=kd))
        backend.advance(1.0 / spec.fps)
        state = backend.read_state()
        err_sum += float(np.abs(state.q_rad - ref[min(k + 1, len(ref) - 1), JOINTS]).mean())
        if state.root.pos_m[2] <= EARLY_STOP_HEIGHT_M:
            fell = True
            break
    return rows.episode(fell, err_sum / max(1, k + 1))


class _Rows:
    def __init__(self, n: int, b) -> None:
        self.p = np.zeros((n, *b.proprio.shape), np.float32)
        self.a = np.zeros((n, *b.actions.shape), np.float32)
        self.g = np.zeros((n, *b.goals.shape), np.float32)
        self.y = np.zeros((n, b.default_q.shape[0]), np.float32)
        self.k = 0

    def add(self, b, label: np.ndarray) -> None:
        k = self.k
        self.p[k], self.a[k], self.g[k], self.y[k] = b.proprio, b.actions, b.goals, label
        self.k += 1

    def episode(self, fell: bool, err: float) -> Episode:
        k = self.k
        return Episode(self.p[:k], self.a[:k], self.g[:k], self.y[:k], fell, err)


_EMULATORS: dict = {}


def _emulator(robot: RobotConfig, latency_s: float):
    """A connected lockstep emulator per command-latency step (2 ms), reused across episodes
    (building the model costs ~0.3 s); nominal friction and masses are kept to restore."""
    from rbfm_sdk.hal.mujoco_backend import MujocoBackend, MujocoOptions

    steps = int(round(latency_s / 0.002))
    if steps not in _EMULATORS:
        backend = MujocoBackend(robot, MujocoOptions(command_latency_s=steps * 0.002))
        backend.connect()
        m = backend.model
        _EMULATORS[steps] = (backend, m.geom_friction[:, 0].copy(), m.body_mass.copy())
    return _EMULATORS[steps]


def train_tracker(robot: RobotConfig, references: list[np.ndarray], out_dir: str | Path, *,
                  cfg: TrackerBCConfig | None = None, tracker_cfg=None, resume: bool = True,
                  progress=print) -> Path:
    """DAgger over ``references`` (each ``(T, 36)``); writes ``tracker.pt`` (checkpoint),
    ``curve.csv``/``curve.png`` and ``state.json`` under ``out_dir`` after every iteration,
    and resumes from them. Returns the checkpoint path."""
    import torch

    from rbfm_sdk.models.checkpoint import load_tracker_checkpoint, save_checkpoint
    from rbfm_sdk.models.configs import TrackerConfig
    from rbfm_sdk.models.tracker import build_tracker

    cfg = cfg or TrackerBCConfig()
    torch.set_num_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, state_path = out / "tracker.pt", out / "state.json"
    torch.manual_seed(cfg.seed)
    start = 0
    if resume and ckpt.exists() and state_path.exists():
        tracker_cfg, net = load_tracker_checkpoint(ckpt)
        start = json.loads(state_path.read_text())["next_iteration"]
        progress(f"resuming at iteration {start} from {ckpt}")
    else:
        tracker_cfg = tracker_cfg or TrackerConfig.demo()
        net = build_tracker(tracker_cfg)
    spec = tracker_cfg.obs
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    data: list[Episode] = _load_data(out) if start else []

    def student(p, a, g):
        with torch.no_grad():
            return net(torch.from_numpy(p)[None], torch.from_numpy(a)[None],
                       torch.from_numpy(g)[None])[0].double().numpy()

    for it in range(start, cfg.iterations):
        t0 = time.monotonic()
        rng = np.random.default_rng([cfg.seed, it])
        beta = cfg.beta0 * max(0.0, 1.0 - it / max(1, cfg.iterations - 1))
        net.eval()
        new = [run_episode(robot, references[int(rng.integers(len(references)))], spec,
                           student=student if it else None, beta=beta, rng=rng, cfg=cfg,
                           push=bool(rng.random() < cfg.push_prob))
               for _ in range(cfg.episodes_per_iteration)]
        data.extend(new)
        loss = _fit(net, opt, data, cfg, rng)
        falls = sum(e.fell for e in new) / len(new)
        save_checkpoint(ckpt, "tracker", tracker_cfg, net,
                        extra={"iteration": it, "recipe": "dagger-balance-teacher",
                               "bc_config": asdict(cfg)})
        _save_data(out, data)
        state_path.write_text(json.dumps({"next_iteration": it + 1}))
        _append_curve(out, it, beta, loss, falls, float(np.mean([e.joint_err_rad for e in new])),
                      sum(len(e.labels) for e in data), time.monotonic() - t0)
        progress(f"iteration {it + 1}/{cfg.iterations}: beta {beta:.2f} loss {loss:.4f} "
                 f"rollout falls {falls:.0%} samples {sum(len(e.labels) for e in data)} "
                 f"({time.monotonic() - t0:.0f} s)")
    _plot_curve(out)
    return ckpt


def _fit(net, opt, data: list[Episode], cfg: TrackerBCConfig, rng) -> float:
    import torch

    p = torch.from_numpy(np.concatenate([e.proprio for e in data]))
    a = torch.from_numpy(np.concatenate([e.actions for e in data]))
    g = torch.from_numpy(np.concatenate([e.goals for e in data]))
    y = torch.from_numpy(np.concatenate([e.labels for e in data]))
    net.train()
    losses = []
    for _ in range(cfg.epochs_per_iteration):
        perm = torch.from_numpy(rng.permutation(len(y)))
        for s in range(0, len(y), cfg.batch_size):
            i = perm[s:s + cfg.batch_size]
            loss = torch.nn.functional.mse_loss(net(p[i], a[i], g[i]), y[i])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
    net.eval()
    return float(np.mean(losses[-max(1, len(losses) // cfg.epochs_per_iteration):]))


def _save_data(out: Path, data: list[Episode]) -> None:
    np.savez(out / "dagger_data.npz", **{  # type: ignore[arg-type]  # numpy stubs: ** vs allow_pickle
        k: np.concatenate([getattr(e, k) for e in data])
        for k in ("proprio", "actions", "goals", "labels")})


def _load_data(out: Path) -> list[Episode]:
    with np.load(out / "dagger_data.npz") as z:
        return [Episode(z["proprio"], z["actions"], z["goals"], z["labels"], False, 0.0)]


def _append_curve(out: Path, *row: float) -> None:
    path = out / "curve.csv"
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["iteration", "beta", "loss", "rollout_fall_rate", "joint_err_rad",
                        "samples", "seconds"])
        w.writerow(row)


def _plot_curve(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with (out / "curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    it = [int(r["iteration"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3))
    ax[0].semilogy(it, [float(r["loss"]) for r in rows], marker="o")
    ax[0].set(xlabel="DAgger iteration", ylabel="BC loss (MSE, raw action)")
    ax[1].plot(it, [float(r["rollout_fall_rate"]) for r in rows], marker="o")
    ax[1].set(xlabel="DAgger iteration", ylabel="rollout fall rate", ylim=(0, 1))
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=100)
    plt.close(fig)
