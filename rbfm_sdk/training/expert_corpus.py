"""A dynamically verified locomotion corpus: what the emulated G1 *did* under the RL expert.

The paper's planner corpus is dynamically verified — part of it synthesised by executing a
pretrained physics policy in simulation (§3.1, appendix; PhysHSI). Here the physics policy
is holosoma's loco expert (:mod:`rbfm_sdk.policies`), driven by scripted velocity programs
that **start and end at a standstill** (the gait starts and stops the kinematic corpus
lacked), in the project's MuJoCo emulator, with domain randomisation per clip (floor
friction, link masses, command latency) and pushes on a share of the clips. Every frame is
the measured 36-dim state at 50 Hz; a clip in which the pelvis drops below
``fall_height_m`` is discarded, never repaired.

Programs (one clip each): walk forward / backward / sideways at a drawn speed, turn in place,
walk in an arc, a speed change, and *walk to a target* (a pursuit controller feeding the
expert's command until the pelvis is within ``stop_radius_m`` of a target placed around the
robot; the target is recorded with the segment, the planner's target condition), and *walk
to a target and reach it* (the PhysHSI stream of the paper: the pursuit stops at arm's length,
``reach_stop_radius_m``, and one hand reaches the target and holds it — the expert keeps the
legs and the balance, the arm's targets come from hand IK on the measured frame, corrected
tick by tick so the palm ends on the target whatever the arm's PD sags; a clip whose palm
ends more than ``reach_tolerance_m`` away is discarded), and *follow a moving target and
reach it while walking* (``moving_fraction`` of the target clips: the target circles, or
wanders, at 0.1–0.35 m/s; a follow controller feeds the target's velocity forward and holds
the pelvis at arm's length facing it, and the hand reaches and keeps the palm on it while
the robot walks along — what the 1 m circle of ``bench_reaching`` asks, which a pursuit
that stops before it reaches never shows). Segments: ``stand`` before and after, the
action in between; a pushed clip labels the second after the push ``recover_balance``; a
moving target is labelled in :data:`FOLLOW_SEGMENT_TICKS` segments, each with the target
where it was when a chunk whose middle lies in the segment was planned (the planner's
condition at a replan is the target's position then, §3.2) — or, with ``follow_lead_s``,
where it was going then (:func:`~rbfm_sdk.runtime.replan.lead_point`: its position plus
``follow_lead_s`` times its velocity), the point the runtime asks a planner trained so with
(``PlannerConfig.target_lead_s``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.hal.types import JointCommand
from rbfm_sdk.motion import CHUNK_LEN, FPS, FRAME_DIM
from rbfm_sdk.runtime.replan import LEAD_BASELINE_S, lead_point
from rbfm_sdk.training.actions import LOCOMOTION_TEXTS, _speed_words, _texts, reach_texts
from rbfm_sdk.training.corpus import Motion, Segment, write_corpus
from rbfm_sdk.training.tracker_bc import cached_emulator

DT_S = 1.0 / FPS
RAMP_S = 0.6  # command ramps up and down (smoothstep) over this long
PREROLL_TICKS = 75  # 1.5 s standing under the expert before a clip is recorded

# action -> (text bases, command sampler (rng -> [vx, vy, wz]), slow, fast thresholds)
PROGRAMS: dict[str, tuple[tuple[str, ...], Callable[[np.random.Generator], np.ndarray],
                          float, float]] = {
    a: (LOCOMOTION_TEXTS[a], sample, slow, fast) for a, (sample, slow, fast) in {
        "walk_forward": (lambda r: np.array([r.uniform(0.2, 0.7), 0.0, 0.0]), 0.35, 0.55),
        "walk_backward": (lambda r: np.array([-r.uniform(0.15, 0.45), 0.0, 0.0]), 0.22, 0.33),
        "walk_left": (lambda r: np.array([0.0, r.uniform(0.15, 0.4), 0.0]), 0.2, 0.3),
        "walk_right": (lambda r: np.array([0.0, -r.uniform(0.15, 0.4), 0.0]), 0.2, 0.3),
        "turn_left": (lambda r: np.array([0.0, 0.0, r.uniform(0.4, 1.0)]), 0.55, 0.75),
        "turn_right": (lambda r: np.array([0.0, 0.0, -r.uniform(0.4, 1.0)]), 0.55, 0.75),
        "walk_arc_left": (lambda r: np.array([r.uniform(0.3, 0.6), 0.0, r.uniform(0.3, 0.6)]),
                          0.4, 0.55),
        "walk_arc_right": (lambda r: np.array([r.uniform(0.3, 0.6), 0.0,
                                               -r.uniform(0.3, 0.6)]), 0.4, 0.55),
    }.items()
}
TARGET_TEXTS = ("walk to the target", "go to the target", "approach the target",
                "walk over to the goal")
STAND_TEXTS = ("stand still", "stand idle", "stay in place", "remain standing")
RECOVER_TEXTS = ("recover balance", "catch your balance", "regain balance after a push")
STOP_TEXTS = ("stop", "stop walking", "halt", "come to a stop")


def stop_texts(seed: int, clip: int) -> tuple[str, ...]:
    """Paraphrases of the stand that ends a clip's motion — a stop, which a script such as
    ``8:stop`` asks for (without them "stop" is nearest to "step back" in the text space).
    Drawn from their own stream, so adding them changed none of the clips."""
    rng = np.random.default_rng((seed, clip))
    return _texts(STOP_TEXTS, ("",), rng, k=2) + _texts(STAND_TEXTS, ("",), rng, k=2)


@dataclass(frozen=True, kw_only=True)
class ExpertCorpusConfig:
    """Clip counts, durations and the domain randomisation (per clip)."""

    policy: str = "holosoma-loco"
    seed: int = 0
    hold_s: tuple[float, float] = (3.0, 8.0)  # the commanded motion
    stand_s: tuple[float, float] = (1.0, 2.0)  # before, and (+1 s) after
    target_fraction: float = 0.3  # of the clips: walk to a target
    change_fraction: float = 0.15  # of the plain programs: a second speed halfway
    push_fraction: float = 0.3
    push_force_n: tuple[float, float] = (40.0, 100.0)
    friction_range: tuple[float, float] = (0.6, 1.2)
    mass_scale_range: tuple[float, float] = (0.9, 1.1)
    latency_s: tuple[float, float] = (0.0, 0.01)
    stop_radius_m: float = 0.45
    reach_fraction: float = 0.7  # of the target clips: stop at arm's length and reach
    reach_stop_radius_m: float = 0.34
    reach_tolerance_m: float = 0.06
    moving_fraction: float = 0.0  # of the target clips: follow a moving target, reach it
    follow_standoff_m: float = 0.36  # pelvis to target (xy) while following
    follow_tolerance_m: float = 0.1  # a kept clip's mean palm error while it follows
    follow_lead_s: float = 0.0  # a moving target's label: led this far (replan.lead_point)
    fall_height_m: float = 0.5


ARM_ONLY = {0: np.array([15, 16, 17, 18]), 1: np.array([22, 23, 24, 25])}  # shoulder, elbow
ARM_GAIN = 0.05  # per tick: the share of the measured palm error's IK step integrated
ARM_BIAS_MAX_RAD = 0.4


@dataclass(frozen=True, kw_only=True)
class ReachPlan:
    """After the pursuit stops: settle, move the palm to the target along a quintic over
    ``reach`` ticks, hold it there for ``hold`` ticks; the clip then ends."""

    side: int  # 0 left, 1 right
    settle: int
    reach: int
    hold: int

    @property
    def ticks(self) -> int:
        return self.settle + self.reach + self.hold

    def weight(self, j: int) -> float:
        """How far along to the target ``j`` ticks after the stop (0..1)."""
        u = min(1.0, max(0.0, (j - self.settle) / self.reach))
        return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def velocity_program(cmd: np.ndarray, stand0: int, hold: int, stand1: int,
                     cmd2: np.ndarray | None = None) -> np.ndarray:
    """Per-tick commands ``(T, 3)``: still, ramp up, hold (``cmd2`` from halfway), ramp down,
    still."""
    ramp = int(round(RAMP_S * FPS))
    n = stand0 + ramp + hold + ramp + stand1
    t = np.arange(n)
    env = (_smoothstep((t - stand0) / ramp)
           * (1.0 - _smoothstep((t - stand0 - ramp - hold) / ramp)))
    out = env[:, None] * cmd[None, :]
    if cmd2 is not None:
        half = stand0 + ramp + hold // 2
        blend = _smoothstep((t - half) / ramp)[:, None]
        out = env[:, None] * ((1.0 - blend) * cmd + blend * cmd2)
    return out


def pursuit_command(pos_xy: np.ndarray, yaw: float, target_xy: np.ndarray,
                    stop_radius_m: float) -> np.ndarray:
    """Heading-frame ``[vx, vy, wz]`` towards the target: turn towards it, walk while roughly
    facing it, slow down inside 1 m, zero within ``stop_radius_m``."""
    d = target_xy - pos_xy
    dist = float(np.hypot(*d))
    if dist < stop_radius_m:
        return np.zeros(3)
    bearing = float(math3d.wrap_angle(np.arctan2(d[1], d[0]) - yaw))
    wz = float(np.clip(1.5 * bearing, -0.8, 0.8))
    vx = float(np.clip(0.6 * (dist - stop_radius_m) + 0.15, 0.0, 0.5)) * max(
        0.0, np.cos(bearing))
    return np.array([vx, 0.0, wz])


def hold_command(pos_xy: np.ndarray, yaw: float, hold: np.ndarray) -> np.ndarray:
    """Heading-frame ``[vx, vy, wz]`` back to the pose ``hold`` = (x, y, yaw) where the
    pursuit stopped: a reaching arm shifts the balance, and the expert, left at a zero
    command, stepped away from the target (0.33 → 0.46–0.70 m in 3 trial clips, 3 s after
    the stop)."""
    d = hold[:2] - pos_xy
    c, s = np.cos(yaw), np.sin(yaw)
    v = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    if np.hypot(*v) < 0.05:
        v[:] = 0.0
    wz = float(math3d.wrap_angle(hold[2] - yaw))
    if abs(wz) < 0.15:
        wz = 0.0
    return np.array([*np.clip(1.5 * v, -0.3, 0.3), np.clip(1.5 * wz, -0.5, 0.5)])


FOLLOW_SEGMENT_TICKS = 10  # a moving target's label is refreshed this often (0.2 s)
FOLLOW_PURSUE_S = 12.0  # a follow clip that has not begun its reach by then is discarded


def follow_command(pos_xy: np.ndarray, yaw: float, target_xy: np.ndarray,
                   target_vel_xy: np.ndarray, standoff_m: float) -> np.ndarray:
    """Heading-frame ``[vx, vy, wz]`` that keeps the pelvis ``standoff_m`` from a moving
    target and faces it: the target's velocity fed forward, the distance error fed back
    along the bearing, the heading turned to the bearing plus the bearing's own rate. While
    the target is well off to the side, the robot turns before it walks on."""
    d = target_xy - pos_xy
    dist = max(float(np.hypot(*d)), 1e-6)
    u = d / dist
    bearing = float(math3d.wrap_angle(np.arctan2(d[1], d[0]) - yaw))
    wz_ff = float(d[0] * target_vel_xy[1] - d[1] * target_vel_xy[0]) / dist ** 2
    wz = float(np.clip(1.5 * bearing + wz_ff, -0.8, 0.8))
    v_w = target_vel_xy + float(np.clip(0.8 * (dist - standoff_m), -0.3, 0.5)) * u
    c, s = np.cos(yaw), np.sin(yaw)
    vx = float(np.clip(c * v_w[0] + s * v_w[1], -0.3, 0.6))
    vy = float(np.clip(-s * v_w[0] + c * v_w[1], -0.35, 0.35))
    if abs(bearing) > 0.8:
        vx = min(vx, 0.1)
    return np.array([vx, vy, wz])


def moving_target(rng: np.random.Generator) -> Callable[[float], np.ndarray]:
    """A follow clip's target, ``t_s -> (3,)`` in the robot world of the clip's start (robot
    at the origin facing +x): a circle around the start, either way round (radius 0.8–1.5
    m, moving at 0.1–0.35 m/s), starting at any bearing (the robot turns to it first:
    targets only ahead taught a planner to let a target that passed it go); a small circle
    within arm's reach in front (centre 0.25–0.4 m ahead, radius 0.1–0.2 m, 0.03–0.1 m/s:
    the robot keeps its standoff and reaches, as ``bench_reaching``'s in-reach case asks; a
    planner that had only walking targets walked into it); or a random walk 1–2 m away
    (0.1–0.3 m/s) at any bearing."""
    from rbfm_sdk.localization.targets import Circle, RandomWalk

    z = float(rng.uniform(0.8, 1.1))
    kind = rng.uniform()
    if kind < 0.45 or kind >= 0.7:
        near = kind >= 0.7
        radius = float(rng.uniform(0.1, 0.2) if near else rng.uniform(0.8, 1.5))
        speed = float(rng.uniform(0.03, 0.1) if near else rng.uniform(0.1, 0.35))
        circle = Circle(radius=radius, period=2.0 * np.pi * radius / speed, z=z,
                        cx=float(rng.uniform(0.25, 0.4)) if near else 0.0,
                        phase=float(rng.uniform(-np.pi, np.pi)))
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        return lambda t_s: circle.position_at(sign * t_s)
    dist, ang = rng.uniform(1.0, 2.0), rng.uniform(-np.pi, np.pi)
    return RandomWalk(speed=float(rng.uniform(0.1, 0.3)), radius=0.6, z=z,
                      cx=float(dist * np.cos(ang)), cy=float(dist * np.sin(ang)),
                      seed=int(rng.integers(2 ** 31))).position_at


class ExpertRecorder:
    """Runs clips under the expert on the training emulators (one per command-latency step,
    shared with DAgger: :func:`~rbfm_sdk.training.tracker_bc.cached_emulator`) and records
    the measured frames."""

    def __init__(self, robot: RobotConfig, cfg: ExpertCorpusConfig) -> None:
        from rbfm_sdk.policies import OnnxPolicy, load_spec

        self.robot, self.cfg = robot, cfg
        self.policy = OnnxPolicy(load_spec(cfg.policy), robot)
        # a reach's state: the arm as the expert observes it (its own targets), the
        # kinematic IK path, and the integrated correction of the measured palm error
        self._arm_seen = np.zeros(0)
        self._arm_kin = np.zeros(0)
        self._arm_bias = np.zeros(0)

    def _act(self, backend, cmd: np.ndarray, state=None,
             arm: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """One expert step; ``arm`` = (joint indices, their targets) overrides those joints.
        Returns the expert's own targets."""
        r = self.robot
        state = backend.read_state() if state is None else state
        seen = state
        if arm is not None:  # the expert sees its own arm, not the reaching one
            cols = arm[0]
            q_obs, dq_obs = state.q_rad.copy(), state.dq_rad_s.copy()
            q_obs[cols], dq_obs[cols] = self._arm_seen, 0.0
            seen = replace(state, q_rad=q_obs, dq_rad_s=dq_obs)
        q = self.policy.step(seen, state.root, cmd)
        out = q.copy()
        if arm is not None:
            self._arm_seen = q[arm[0]]
            out[arm[0]] = arm[1]
        backend.write_command(JointCommand.position(
            r, np.clip(out, r.q_min, r.q_max), self.policy.kp_nm_per_rad,
            self.policy.kd_nm_s_per_rad))
        return q

    def _kinematics(self):  # noqa: ANN202
        if not hasattr(self, "_kin"):
            from rbfm_sdk.training.ik import G1Kinematics

            self._kin = G1Kinematics(self.robot)
        return self._kin

    def record(self, commands: np.ndarray | None, rng: np.random.Generator, *,
               target_w: np.ndarray | None = None, max_ticks: int = 0, pursue_from: int = 0,
               push_tick: int | None = None, reach: ReachPlan | None = None
               ) -> tuple[np.ndarray, np.ndarray] | None:
        """Frames ``(T, 36)`` and the commands actually sent ``(T, 3)``, or ``None`` if the
        robot fell. ``commands``: the velocity program; or ``target_w`` with ``max_ticks``
        for the pursuit controller from tick ``pursue_from`` (the clip ends 1.5 s after it
        stopped, or after ``reach``; ``None`` if it never got there, or the palm did not)."""
        c = self.cfg
        backend = self._start(rng)
        n = len(commands) if commands is not None else max_ticks
        frames = np.zeros((n, FRAME_DIM))
        sent = np.zeros((n, 3))
        stopped_at = -1
        stop_radius = c.stop_radius_m if reach is None else c.reach_stop_radius_m
        arm: tuple[np.ndarray, np.ndarray] | None = None
        palm0 = np.zeros(3)
        hold = np.zeros(3)
        q_expert = self.policy.default_q
        for k in range(n):
            state = self._measure(backend, frames[k])
            if state is None:
                return None
            root = state.root
            assert root is not None
            if commands is not None:
                cmd = commands[k]
            else:
                assert target_w is not None
                cmd = pursuit_command(root.pos_m[:2], float(math3d.yaw(root.quat_wxyz)),
                                      target_w[:2], stop_radius)
                if k < pursue_from:
                    cmd = np.zeros(3)
                elif stopped_at < 0 and not cmd.any():
                    stopped_at = k
                if stopped_at >= 0:
                    if reach is None:
                        cmd = np.zeros(3)
                    else:
                        if k == stopped_at:
                            hold = np.array([*root.pos_m[:2], math3d.yaw(root.quat_wxyz)])
                        cmd = hold_command(root.pos_m[:2], float(math3d.yaw(root.quat_wxyz)),
                                           hold)
                    j = k - stopped_at
                    if j >= (int(1.5 * FPS) if reach is None else reach.ticks):
                        frames, sent = frames[:k + 1], sent[:k + 1]
                        break
                    if reach is not None and j >= reach.settle:
                        if arm is None:
                            arm, palm0 = self._begin_reach(frames[k], reach.side, q_expert)
                        arm = self._arm_step(frames[k], reach, j, target_w, arm, palm0)
            sent[k] = cmd
            q_expert = self._act(backend, cmd, state, arm)
            if push_tick is not None and k == push_tick:
                ang = rng.uniform(-np.pi, np.pi)
                f = rng.uniform(*c.push_force_n)
                backend.push(str(rng.choice(["torso_link", "pelvis"])),
                             (f * np.cos(ang), f * np.sin(ang), 0.0), 0.1)
            backend.advance(DT_S)
        if commands is None and stopped_at < 0:
            return None  # never reached the target in time
        if reach is not None:
            assert target_w is not None
            if np.linalg.norm(self._palm(frames[-1], reach.side) - target_w) > \
                    c.reach_tolerance_m:
                return None  # the palm did not get there
        return frames, sent

    def _start(self, rng: np.random.Generator):  # noqa: ANN202 (the emulator backend)
        """A training emulator with this clip's randomisation, the robot settled standing
        under the expert (not recorded)."""
        c = self.cfg
        backend, friction, mass = cached_emulator(self.robot, float(rng.uniform(*c.latency_s)))
        m = backend.model
        m.geom_friction[:, 0] = friction * rng.uniform(*c.friction_range)
        m.body_mass[:] = mass
        m.body_mass[1:] *= rng.uniform(*c.mass_scale_range, size=m.nbody - 1)
        backend.reset(q_rad=self.policy.default_q)
        self.policy.reset()
        for _ in range(PREROLL_TICKS):
            self._act(backend, np.zeros(3))
            backend.advance(DT_S)
        return backend

    def record_follow(self, target: Callable[[float], np.ndarray], rng: np.random.Generator,
                      *, pursue_from: int, reach: ReachPlan
                      ) -> tuple[np.ndarray, np.ndarray, int] | None:
        """Follow a moving ``target`` (``t_s -> (3,)``, clip time) from tick ``pursue_from``
        and reach it with a hand once within 0.15 m of the standoff, keeping the palm on it
        while the robot walks along (:func:`follow_command`): frames ``(T, 36)``, the target
        per tick ``(T, 3)`` and the tick the reach began; ``None`` if the robot fell, never
        came near within :data:`FOLLOW_PURSUE_S`, or the palm's mean error from the end of
        the reach on exceeds ``follow_tolerance_m``."""
        c = self.cfg
        backend = self._start(rng)
        n = pursue_from + int(FOLLOW_PURSUE_S * FPS) + reach.ticks
        frames = np.zeros((n, FRAME_DIM))
        targets = np.array([target(k * DT_S) for k in range(n + 1)])
        near_at = -1
        arm: tuple[np.ndarray, np.ndarray] | None = None
        palm0_h = np.zeros(3)
        errors: list[float] = []
        q_expert = self.policy.default_q
        for k in range(n):
            state = self._measure(backend, frames[k])
            if state is None:
                return None
            root = state.root
            assert root is not None
            cmd = np.zeros(3)
            if k >= pursue_from:
                cmd = follow_command(root.pos_m[:2], float(math3d.yaw(root.quat_wxyz)),
                                     targets[k, :2], (targets[k + 1, :2] - targets[k, :2]) / DT_S,
                                     c.follow_standoff_m)
                dist = float(np.hypot(*(targets[k, :2] - root.pos_m[:2])))
                if near_at < 0 and dist < c.follow_standoff_m + 0.15:
                    near_at = k
                elif near_at < 0 and k - pursue_from > FOLLOW_PURSUE_S * FPS:
                    return None
            if near_at >= 0:
                j = k - near_at
                if j >= reach.ticks:
                    frames, targets = frames[:k], targets[:k]
                    break
                if j >= reach.settle:
                    origin, yaw = math3d.heading_frame(root.pos_m, root.quat_wxyz)
                    if arm is None:  # the reach starts where the palm is, body-relative
                        arm, palm0 = self._begin_reach(frames[k], reach.side, q_expert)
                        palm0_h = math3d.point_to_heading(palm0, origin, yaw)
                    palm0 = math3d.point_from_heading(palm0_h, origin, yaw)
                    arm = self._arm_step(frames[k], reach, j, targets[k], arm, palm0)
                    if j >= reach.settle + reach.reach:
                        errors.append(float(np.linalg.norm(
                            self._palm(frames[k], reach.side) - targets[k])))
            q_expert = self._act(backend, cmd, state, arm)
            backend.advance(DT_S)
        if not errors or float(np.mean(errors)) > c.follow_tolerance_m:
            return None
        return frames, targets[:len(frames)], near_at

    def _measure(self, backend, out: np.ndarray):  # noqa: ANN001, ANN202 (backend, state)
        """The measured state, its 36-dim frame written into ``out``; ``None`` once the
        pelvis is below ``fall_height_m`` (a fall: the clip is discarded)."""
        state = backend.read_state()
        root = state.root
        assert root is not None
        if root.pos_m[2] < self.cfg.fall_height_m:
            return None
        out[0:3], out[3:7], out[7:] = root.pos_m, root.quat_wxyz, state.q_rad
        return state

    def _begin_reach(self, frame: np.ndarray, side: int, q_expert: np.ndarray
                     ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        """A reach takes the arm over from the expert's own last targets: ``(arm, the palm's
        start)``; the expert goes on seeing its arm where it left it."""
        cols = ARM_ONLY[side]
        self._arm_seen = frame[7:][cols]
        return (cols, q_expert[cols].copy()), self._palm(frame, side)

    def _palm(self, frame: np.ndarray, side: int) -> np.ndarray:
        kin = self._kinematics()
        kin.set_frame(frame)
        return kin.hand_pos(side).copy()

    def _arm_step(self, frame: np.ndarray, reach: ReachPlan, j: int, target_w: np.ndarray,
                  arm: tuple[np.ndarray, np.ndarray], palm0: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The reaching arm's next targets: a kinematic hand-IK path (solved from the last
        kinematic arm, not the measured one: smooth, no feedback through the arm's slow PD)
        toward the palm's point on its way to the target, plus a slowly integrated
        correction from the *measured* palm error (the PD sags under gravity). Integrating
        the measured error alone at 0.3 per tick oscillated the arm by up to 1.4 rad."""
        cols = arm[0]
        kin = self._kinematics()
        if j == reach.settle:
            self._arm_kin = frame[7:][cols].copy()
            self._arm_bias = arm[1] - self._arm_kin  # continuous with the expert's targets
        w = reach.weight(j)
        goal = (1.0 - w) * palm0 + w * target_w
        f_kin = frame.copy()
        f_kin[7:][cols] = self._arm_kin
        self._arm_kin = kin.solve_hand(f_kin, reach.side, goal, f_kin[7:], joints=cols).q[cols]
        measured = kin.solve_hand(frame, reach.side, goal, frame[7:], joints=cols).q[cols]
        self._arm_bias = np.clip(self._arm_bias + ARM_GAIN * (measured - frame[7:][cols]),
                                 -ARM_BIAS_MAX_RAD, ARM_BIAS_MAX_RAD)
        r = self.robot
        return cols, np.clip(self._arm_kin + self._arm_bias, np.asarray(r.q_min)[cols],
                             np.asarray(r.q_max)[cols])


def _seg(start: int, end: int, action: str, texts: tuple[str, ...],
         target: np.ndarray | None = None) -> Segment:
    return Segment(start=start, end=end, action=action, texts=texts,
                   target_w=None if target is None else (float(target[0]), float(target[1]),
                                                         float(target[2])))


def corpus_follow_lead_s(corpora: list[str] | tuple[str, ...]) -> float:
    """The ``follow_lead_s`` the expert corpora among ``corpora`` labelled their moving
    targets with (0 without any): the ``PlannerConfig.target_lead_s`` of a planner trained
    on them. Corpora with follow clips labelled with different leads are refused."""
    import json

    leads: dict[float, str] = {}
    for c in corpora:
        card = Path(c) / "card.json"
        if not card.is_file():
            continue
        cur = json.loads(card.read_text()).get("curation") or {}
        rand = cur.get("randomisation") or {}
        if cur.get("generator") == "expert" and rand.get("moving_fraction", 0.0) > 0.0:
            leads.setdefault(float(rand.get("follow_lead_s", 0.0)), str(c))
    if len(leads) > 1:
        raise ValueError("corpora label moving targets with different leads: " + ", ".join(
            f"{c} follow_lead_s={lead:g}" for lead, c in sorted(leads.items())))
    return next(iter(leads), 0.0)


def _follow_clip(rec: ExpertRecorder, i: int, rng: np.random.Generator, stand0: int,
                 stand_texts: tuple[str, ...]) -> Motion | None:
    """A follow clip: stand, then follow the moving target and reach it while walking; the
    target relabelled every :data:`FOLLOW_SEGMENT_TICKS` ticks (see the module docstring)."""
    reach = ReachPlan(side=int(rng.integers(2)), settle=int(rng.uniform(0.2, 0.4) * FPS),
                      reach=int(rng.uniform(1.0, 1.5) * FPS),
                      hold=int(rng.uniform(4.0, 12.0) * FPS))
    out = rec.record_follow(moving_target(rng), rng, pursue_from=stand0, reach=reach)
    if out is None:
        return None
    frames, targets, _ = out
    action = "reach_left" if reach.side == 0 else "reach_right"
    texts = reach_texts(reach.side, True, rng)
    before = CHUNK_LEN // 2  # a chunk's label is read at its middle frame, planned this earlier
    baseline = int(round(LEAD_BASELINE_S * FPS))
    segs = [_seg(0, stand0, "stand", stand_texts)]
    for a in range(stand0, len(frames), FOLLOW_SEGMENT_TICKS):
        b = min(a + FOLLOW_SEGMENT_TICKS, len(frames))
        k = max(0, (a + b) // 2 - before)
        label = lead_point(targets[k], targets[max(0, k - baseline)], LEAD_BASELINE_S,
                           rec.cfg.follow_lead_s)
        segs.append(_seg(a, b, action, texts, label))
    return Motion(name=f"expert_s{rec.cfg.seed}_follow_{i:05d}",
                  frames=frames.astype(np.float32), segments=tuple(segs),
                  source="expert:holosoma-loco")


def _clip(rec: ExpertRecorder, i: int, rng: np.random.Generator) -> Motion | None:
    c = rec.cfg
    stand0 = int(rng.uniform(*c.stand_s) * FPS)
    stand1 = int((rng.uniform(*c.stand_s) + 1.0) * FPS)
    hold = int(rng.uniform(*c.hold_s) * FPS)
    ramp = int(round(RAMP_S * FPS))
    stand_texts = _texts(STAND_TEXTS, ("",), rng)
    pushed = rng.uniform() < c.push_fraction
    if rng.uniform() < c.target_fraction:
        rm = np.random.default_rng((c.seed, i, 2))  # own stream, as the reaches' below
        if rm.uniform() < c.moving_fraction:
            return _follow_clip(rec, i, rm, stand0, stand_texts)
        dist, ang = rng.uniform(1.0, 3.0), rng.uniform(-np.pi, np.pi)
        target = np.array([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(0.8, 1.1)])
        rr = np.random.default_rng((c.seed, i, 1))  # own stream: the other clips unchanged
        reach = None
        if rr.uniform() < c.reach_fraction:
            reach = ReachPlan(side=int(rr.integers(2)), settle=int(rr.uniform(0.2, 0.5) * FPS),
                              reach=int(rr.uniform(1.0, 1.6) * FPS),
                              hold=int(rr.uniform(1.0, 2.0) * FPS))
        out = rec.record(None, rng, target_w=target, max_ticks=int(20 * FPS),
                         pursue_from=stand0, reach=reach)
        if out is None:
            return None
        frames, sent = out
        if reach is not None:  # one segment, as the synthetic walk-and-reach: approach + reach
            action = "reach_left" if reach.side == 0 else "reach_right"
            segs = [_seg(0, stand0, "stand", stand_texts),
                    _seg(stand0, len(frames), action, reach_texts(reach.side, True, rr),
                         target)]
            return Motion(name=f"expert_s{c.seed}_reach_{i:05d}",
                          frames=frames.astype(np.float32), segments=tuple(segs),
                          source="expert:holosoma-loco")
        moving = np.flatnonzero(np.abs(sent).sum(1) > 0)
        end = int(moving[-1]) + 1 if moving.size else stand0 + 1
        segs = [_seg(0, stand0, "stand", stand_texts),
                _seg(stand0, end, "walk_to_target", _texts(TARGET_TEXTS, ("",), rng), target)]
        if end < len(frames):
            segs.append(_seg(end, len(frames), "stand", stop_texts(c.seed, i)))
        return Motion(name=f"expert_s{c.seed}_target_{i:05d}", frames=frames.astype(np.float32),
                      segments=tuple(segs), source="expert:holosoma-loco")
    action = str(rng.choice(list(PROGRAMS)))
    bases, sample, slow, fast = PROGRAMS[action]
    cmd = sample(rng)
    cmd2 = None
    if rng.uniform() < c.change_fraction and action in ("walk_forward", "walk_backward"):
        cmd2 = sample(rng)
    program = velocity_program(cmd, stand0, hold, stand1, cmd2)
    speed = float(np.hypot(cmd[0], cmd[1]) or abs(cmd[2]))
    push_tick = int(rng.integers(stand0 + ramp, stand0 + ramp + hold)) if pushed else None
    out = rec.record(program, rng, push_tick=push_tick)
    if out is None:
        return None
    frames, _ = out
    words = ("",) if cmd2 is not None else _speed_words(speed, slow, fast)
    a0, a1 = stand0, stand0 + 2 * ramp + hold
    segs = [_seg(0, a0, "stand", stand_texts), _seg(a0, a1, action, _texts(bases, words, rng)),
            _seg(a1, len(frames), "stand", stop_texts(c.seed, i))]
    if push_tick is not None:  # the second after the push: a recovery, labelled as such
        p0, p1 = push_tick, min(push_tick + FPS, a1)
        segs = [segs[0], _seg(a0, p0, action, segs[1].texts),
                _seg(p0, p1, "recover_balance", _texts(RECOVER_TEXTS, ("",), rng)),
                *([_seg(p1, a1, action, segs[1].texts)] if p1 < a1 else []), segs[2]]
    name = f"expert_s{c.seed}_{action}_{i:05d}{'_push' if pushed else ''}"
    return Motion(name=name, frames=frames.astype(np.float32), segments=tuple(segs),
                  source="expert:holosoma-loco")


def build_expert_corpus(robot: RobotConfig, out_dir: str | Path, *, hours: float,
                        cfg: ExpertCorpusConfig | None = None,
                        progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Record clips until ``hours`` of kept motion; write the corpus and its card (how many
    hours the expert made, with which randomisation, how many clips fell)."""
    cfg = cfg or ExpertCorpusConfig()
    rng = np.random.default_rng(cfg.seed)
    rec = ExpertRecorder(robot, cfg)
    motions: list[Motion] = []
    frames = fell = 0
    goal = int(hours * 3600 * FPS)
    t0 = time.monotonic()
    i = 0
    while frames < goal:
        m = _clip(rec, i, rng)
        i += 1
        if m is None:
            fell += 1
            continue
        motions.append(m)
        frames += m.n_frames
        if progress is not None:
            progress("expert clips", frames, goal)
    wall = time.monotonic() - t0
    curation = {"generator": "expert", "policy": cfg.policy, "clips": i, "kept": len(motions),
                "discarded_fell_or_missed": fell, "wall_s": round(wall, 1),
                "randomisation": asdict(cfg)}
    return write_corpus(motions, out_dir, name=f"rbfm-expert-{cfg.policy}-seed{cfg.seed}",
                        curation=curation)
