"""The expert corpus's own loop: clips run under the RL expert on the training emulators, with
this clip's domain randomisation, the measured 36-dim frames recorded at 50 Hz; a clip in
which the robot falls, never gets to its target or whose palm misses it is discarded
(``None``), never repaired."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.falls import is_fallen
from rbfm_sdk.hal.types import JointCommand
from rbfm_sdk.motion import FPS, FRAME_DIM
from rbfm_sdk.training.expert_config import ExpertCorpusConfig
from rbfm_sdk.training.expert_control import follow_command, hold_command, pursuit_command
from rbfm_sdk.training.expert_reach import Arm, ReachingArm, ReachPlan
from rbfm_sdk.training.tracker_bc import cached_emulator

DT_S = 1.0 / FPS
PREROLL_TICKS = 75  # 1.5 s standing under the expert before a clip is recorded
FOLLOW_PURSUE_S = 12.0  # a follow clip that has not begun its reach by then is discarded


class ExpertRecorder:
    """Runs clips under the expert on the training emulators (one per command-latency step,
    shared with DAgger: :func:`~rbfm_sdk.training.tracker_bc.cached_emulator`) and records
    the measured frames."""

    def __init__(self, robot: RobotConfig, cfg: ExpertCorpusConfig) -> None:
        from rbfm_sdk.policies import OnnxPolicy, load_spec

        self.robot, self.cfg = robot, cfg
        self.policy = OnnxPolicy(load_spec(cfg.policy), robot)
        self.arm = ReachingArm(robot)  # a reach clip's arm (hand IK)

    def _act(self, backend, cmd: np.ndarray, state=None,  # noqa: ANN001 (backend, state)
             arm: Arm | None = None) -> np.ndarray:
        """One expert step; ``arm`` = (joint indices, their targets) overrides those joints.
        Returns the expert's own targets."""
        r = self.robot
        state = backend.read_state() if state is None else state
        seen = state
        if arm is not None:  # the expert sees its own arm, not the reaching one
            seen = self.arm.observed(state, arm[0])
        q = self.policy.step(seen, state.root, cmd)
        out = q.copy()
        if arm is not None:
            self.arm.seen = q[arm[0]]
            out[arm[0]] = arm[1]
        backend.write_command(JointCommand.position(
            r, np.clip(out, r.q_min, r.q_max), self.policy.kp_nm_per_rad,
            self.policy.kd_nm_s_per_rad))
        return q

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
        arm: Arm | None = None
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
                            arm, palm0 = self.arm.begin(frames[k], reach.side, q_expert)
                        arm = self.arm.step(frames[k], reach, j, target_w, arm, palm0)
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
            if np.linalg.norm(self.arm.palm(frames[-1], reach.side) - target_w) > \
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
        arm: Arm | None = None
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
                        arm, palm0 = self.arm.begin(frames[k], reach.side, q_expert)
                        palm0_h = math3d.point_to_heading(palm0, origin, yaw)
                    palm0 = math3d.point_from_heading(palm0_h, origin, yaw)
                    arm = self.arm.step(frames[k], reach, j, targets[k], arm, palm0)
                    if j >= reach.settle + reach.reach:
                        errors.append(float(np.linalg.norm(
                            self.arm.palm(frames[k], reach.side) - targets[k])))
            q_expert = self._act(backend, cmd, state, arm)
            backend.advance(DT_S)
        if not errors or float(np.mean(errors)) > c.follow_tolerance_m:
            return None
        return frames, targets[:len(frames)], near_at

    def _measure(self, backend, out: np.ndarray):  # noqa: ANN001, ANN202 (backend, state)
        """The measured state, its 36-dim frame written into ``out``; ``None`` once the
        pelvis is at or below ``fall_height_m`` (a fall, :func:`~rbfm_sdk.falls.is_fallen`:
        the clip is discarded)."""
        state = backend.read_state()
        root = state.root
        assert root is not None
        if is_fallen(root.pos_m[2], self.cfg.fall_height_m):
            return None
        out[0:3], out[3:7], out[7:] = root.pos_m, root.quat_wxyz, state.q_rad
        return state
