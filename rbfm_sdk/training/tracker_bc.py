"""Demo tracker training in the project's MuJoCo emulator: DAgger from a privileged teacher.

The paper's BFM is trained with PPO on 100 M frames on 64 GPUs (appendix "Additional
Details"); two CPU cores cannot do that. This recipe instead distils a **privileged walking
teacher** into the BFM architecture (:mod:`rbfm_sdk.models.tracker`) by DAgger:

* the teacher sends the reference joints plus the reference's inverse-dynamics feed-forward
  over the PD stiffness (``q* = q_ref + tau_ff / kp``, :mod:`rbfm_sdk.dynamics`: the stiff PD
  then holds the reference instead of sagging under gravity and lagging the motion), plus a
  centre-of-mass feedback on the stance ankles computed from the emulator's full state
  (whole-body CoM and its velocity against the reference's, over the reference's stance feet)
  — information the robot does not have;
* the student is a BFM with the same feed-forward computed *outside* the network by the
  runtime (``ObsSpec.feedforward = "inverse_dynamics"``: it needs only the reference and the
  robot model), so the network learns the feedback: labels are the teacher's targets minus
  the feed-forward. It sees only what the deployed tracker sees (proprioception, its own
  action history, the goal frames); rollouts are executed by the teacher with probability
  ``beta`` (decaying per iteration) and by the student otherwise, and every visited state is
  labelled with the teacher's action;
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
from typing import Any

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.dynamics import ReferenceDynamics
from rbfm_sdk.falls import FALLING_HEIGHT_M, is_fallen
from rbfm_sdk.hal.types import JointCommand
from rbfm_sdk.models.observation import FEEDFORWARD_OFFSETS
from rbfm_sdk.motion import FPS, JOINTS, ROOT_POS, ROOT_QUAT

PUSH_BODIES = ("torso_link", "pelvis")
EARLY_STOP_HEIGHT_M = FALLING_HEIGHT_M  # end a rollout early: a fall (rbfm_sdk.falls)


@dataclass(frozen=True, kw_only=True)
class BalanceGains:
    """Teacher feedback ``u = com_kp·e + com_kd·v`` added to the stance ankles' pitch (x) and
    roll (−y): ``e`` is the whole-body CoM relative to the stance feet minus the same for the
    reference (m, each in its own heading frame), ``v`` the CoM velocity minus the
    reference's (m/s). From a grid on the demo corpus' 23 test motions (lockstep, no pushes;
    ``python benchmarks/bench_tracker.py`` reports the teacher): com_kp 4 tracks 22, com_kp 6
    tracks 20. A hip strategy (``−0.5·u`` on the stance hips: 21 tracked) ran away in closed
    loop with the planner (at ``−u``: pelvis pitched 57° in 3.6 s of "wave right hand"): left
    out."""

    com_kp: float = 4.0
    com_kd: float = 0.8


class BalanceTeacher:
    """Privileged teacher over a connected :class:`~rbfm_sdk.hal.mujoco_backend.MujocoBackend`:
    reference + inverse-dynamics feed-forward (nominal model) + CoM feedback (see
    :class:`BalanceGains`)."""

    goal_offsets = FEEDFORWARD_OFFSETS  # frames k, k+1, k+2: the target is for k+1

    def __init__(self, robot: RobotConfig, backend,
                 dynamics: ReferenceDynamics | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.dynamics = dynamics or ReferenceDynamics(robot)
        self.robot, self.backend, self.g = robot, backend, BalanceGains()
        m = backend.model
        self._feet = [m.body(f"{s}_ankle_roll_link").id for s in ("left", "right")]
        self._jac = np.zeros((3, m.nv))
        idx = robot.joint_index
        self._ankle_pitch = np.array([idx(f"{s}_ankle_pitch_joint") for s in ("left", "right")])
        self._ankle_roll = np.array([idx(f"{s}_ankle_roll_joint") for s in ("left", "right")])

    def target(self, window: np.ndarray) -> np.ndarray:
        """Joint targets ``(n,)`` for reference frame ``window[1]`` of three consecutive
        frames ``(3, 36)`` (see :attr:`goal_offsets`), clamped into the limits."""
        return self.targets(window)[0]

    def targets(self, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`target` and the feed-forward part of it, ``tau_ff / kp`` ``(n,)``."""
        m, d, g = self.backend.model, self.backend.data, self.g
        ref = self.dynamics.frame(window)
        self._mj.mj_jacSubtreeCom(m, d, self._jac, 1)
        st = ref.stance
        e = _heading(d.qpos[3:7], d.subtree_com[1] - d.xpos[self._feet][st].mean(axis=0)) \
            - _heading(window[1, ROOT_QUAT], ref.com_m - ref.feet_m[st].mean(axis=0))
        v = _heading(d.qpos[3:7], self._jac @ d.qvel) \
            - _heading(window[1, ROOT_QUAT], ref.com_vel_m_s)
        ff = ref.tau_nm / self.robot.kp
        q = window[1, JOINTS] + ff
        q[self._ankle_pitch[st]] += g.com_kp * e[0] + g.com_kd * v[0]
        q[self._ankle_roll[st]] -= g.com_kp * e[1] + g.com_kd * v[1]
        return np.clip(q, self.robot.q_min, self.robot.q_max), ff



def random_push(backend: Any, rng: np.random.Generator, force_n: float) -> None:
    """The paper's perturbation during data collection: ``force_n`` horizontal, in a random
    direction, for 0.1 s on the torso or the pelvis (the direction drawn before the body)."""
    ang = rng.uniform(0, 2 * np.pi)
    backend.push(PUSH_BODIES[int(rng.integers(2))],
                 [force_n * math.cos(ang), force_n * math.sin(ang), 0.0], 0.1)

def _heading(quat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """The xy of world vector ``vec`` in the heading frame of orientation ``quat``."""
    heading = float(math3d.yaw(quat))
    c, s = math.cos(heading), math.sin(heading)
    return np.array([c * vec[0] + s * vec[1], -s * vec[0] + c * vec[1]])


@dataclass(frozen=True, kw_only=True)
class TrackerBCConfig:
    iterations: int = 6
    episodes_per_iteration: int = 24
    episode_s: float = 8.0
    beta0: float = 1.0  # teacher execution probability at iteration 0, decays linearly to 0
    push_prob: float = 0.5  # per episode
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


def start_at_reference(backend, ref: np.ndarray) -> None:
    """Reset the emulator to the reference's first frame *and its velocity* (a walk cut out
    mid-gait starts with its centre of mass moving at ~0.2 m/s; from rest the robot lags it
    and tips over on the first step). 2 mm above the floor."""
    import mujoco

    qvel = np.zeros(backend.model.nv)
    if len(ref) > 1:
        mujoco.mj_differentiatePos(backend.model, qvel, 1.0 / FPS, ref[0], ref[1])
    backend.reset(ref[0, JOINTS], ref[0, ROOT_POS] + [0, 0, 0.002], ref[0, ROOT_QUAT], qvel)


def run_episode(robot: RobotConfig, ref: np.ndarray, spec, *, student=None, beta: float = 1.0,
                rng: np.random.Generator, cfg: TrackerBCConfig, push: bool) -> Episode:
    """Roll out one reference ``(T, 36)`` in the emulator and label every state.

    ``student`` is a callable ``(proprio, actions, goals) -> raw action (n,)`` or None.
    """
    from rbfm_sdk.models.observation import ObservationBuilder

    backend, friction, mass = cached_emulator(robot, float(rng.uniform(0.0,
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
    start_at_reference(backend, ref)
    teacher = BalanceTeacher(robot, backend, _reference_dynamics(robot))
    state = backend.read_state()
    builder.reset(state)
    for k in range(n_ticks):
        if k == push_tick:
            random_push(backend, rng, cfg.push_force_n)
        builder.observe(state, state.root, reference_window(ref, k, spec.goal_offsets))
        q_teacher, ff = teacher.targets(reference_window(ref, k, BalanceTeacher.goal_offsets))
        if spec.feedforward == "none":
            ff = np.zeros_like(ff)
        label = builder.hold_action(q_teacher - ff)  # the network's part of the target
        rows.add(builder, label)
        act = label
        if student is not None and rng.random() >= beta:
            act = student(builder.proprio, builder.actions, builder.goals)
        builder.record_action(act)
        q_cmd = np.clip(builder.default_q + builder.action_scale * act + ff, robot.q_min,
                        robot.q_max)
        backend.write_command(JointCommand.position(robot, q_cmd, kp=kp, kd=kd))
        backend.advance(1.0 / spec.fps)
        state = backend.read_state()
        err_sum += float(np.abs(state.q_rad - ref[min(k + 1, len(ref) - 1), JOINTS]).mean())
        if is_fallen(state.root.pos_m[2], EARLY_STOP_HEIGHT_M):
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
_DYNAMICS: list[ReferenceDynamics] = []


def _reference_dynamics(robot: RobotConfig) -> ReferenceDynamics:
    """One teacher model for every episode (like :func:`cached_emulator`, one robot per process)."""
    if not _DYNAMICS:
        _DYNAMICS.append(ReferenceDynamics(robot))
    return _DYNAMICS[0]


def cached_emulator(robot: RobotConfig, latency_s: float):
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
                        extra={"iteration": it, "recipe": "dagger-feedforward-teacher",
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
