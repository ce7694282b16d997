"""An ONNX RL policy driven from HAL state by its :class:`~rbfm_sdk.policies.spec.PolicySpec`.

Load-time checks (each failure names the spec, the field and what was expected): the model
file's sha256, the input/output tensor names and widths (the observation width follows from
the terms), the joint names of the metadata against the robot's, and the gains' lengths.
Policy joints are mapped to the SDK motor order by name; robot joints the policy does not
drive (a legs-only policy) are held at the robot config's default pose and standby gains.

One :meth:`OnnxPolicy.step` per 50 Hz tick: observation from the state and a velocity
command ``[vx, vy, wz]`` (heading frame) or, for a tracking policy, the reference window
(:mod:`rbfm_sdk.policies.reference_terms`), the phase clock advanced first (as holosoma's
loop does), one inference, the action mapped to joint targets. History is per term
(``history_length``, holosoma) or of whole frames (``frame_history``, TWIST2: the frame now,
then the previous frames oldest first, then the ``tail`` terms). The observation and action
buffers are preallocated; the step allocates only small temporaries and ONNX Runtime's output.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.hashing import sha256_file
from rbfm_sdk.interfaces import Infer, Staged, run_staged
from rbfm_sdk.policies.reference_terms import ReferenceTerms, anchor_ori_6d, roll_pitch
from rbfm_sdk.policies.spec import TERM_DIMS, ObsTerm, PolicySpec

GRAVITY_W = np.array([0.0, 0.0, -1.0])


def _session(path: Path, what: str) -> Any:
    try:
        import onnxruntime as ort
    except ImportError:
        raise ConfigError(f"{what}: onnxruntime is not installed (pip install "
                          f"'rbfm-sdk[experts]')") from None
    options = ort.SessionOptions()
    # one thread: ONNX Runtime's spinning pool would steal the loop's core (PRIOR_ART #8)
    options.intra_op_num_threads = int(os.environ.get("RBFM_ORT_THREADS", "1"))
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ConfigError(f"{what}: {path} is not a loadable ONNX model ({exc})") from exc


def _decode(value: str, encoding: str, key: str, what: str) -> list[Any]:
    try:
        out = json.loads(value) if encoding == "json" else next(csv.reader(io.StringIO(value)))
    except (ValueError, StopIteration) as exc:
        raise ConfigError(f"{what}: ONNX metadata {key!r} is not {encoding} ({exc})") from None
    if not isinstance(out, list):
        raise ConfigError(f"{what}: ONNX metadata {key!r} is not a list")
    return out


class OnnxPolicy:
    """See the module docstring. ``kp_nm_per_rad`` / ``kd_nm_s_per_rad`` / ``default_q``
    are in SDK order."""

    def __init__(self, spec: PolicySpec, robot: RobotConfig) -> None:
        self.spec, self.robot = spec, robot
        what = f"policy {spec.name!r} ({spec.source_file})"
        if abs(spec.rate_hz * robot.control_dt_s - 1.0) > 1e-6:
            raise ConfigError(f"{what}: rate_hz = {spec.rate_hz}, but the robot's control loop "
                              f"runs at {1 / robot.control_dt_s:g} Hz")
        path = spec.model_path()
        get = f"; get it from {spec.get}" if spec.get else ""
        if not path.is_file():
            raise ConfigError(f"{what}: model file {path} not found{get}")
        digest = sha256_file(path)
        if digest != spec.sha256:
            raise ConfigError(f"{what}: {path.name} has sha256 {digest}, the spec pins "
                              f"{spec.sha256} (a different or corrupted model{get})")
        self.model_path = path
        self._session = _session(path, what)
        meta = self._session.get_modelmeta().custom_metadata_map
        names = self._metadata_list(spec.names_metadata, meta, what) or spec.joint_names
        assert names is not None
        self.joint_names = tuple(str(n) for n in names)
        unknown = [n for n in self.joint_names if n not in robot.joint_names]
        if unknown:
            raise ConfigError(f"{what}: joint(s) {', '.join(unknown)} are not joints of robot "
                              f"{robot.robot_id}; valid: {', '.join(robot.joint_names)}")
        self._idx = np.array([robot.joint_index(n) for n in self.joint_names])
        n = len(self._idx)
        kp = self._gain(spec.kp, spec.kp_metadata, meta, n, "kp", what)
        kd = self._gain(spec.kd, spec.kd_metadata, meta, n, "kd", what)
        self._scale: float | np.ndarray = spec.action_scale
        if spec.action_scale_metadata is not None:  # BeyondMimic: 0.25 · effort / stiffness
            self._scale = self._gain(None, spec.action_scale_metadata, meta, n,
                                     "action scale", what)
        bad_default = sorted(set(spec.default_q_rad) - set(self.joint_names))
        if bad_default:
            raise ConfigError(f"{what}: joints.default_q_rad names joint(s) the policy does "
                              f"not drive: {', '.join(bad_default)}")
        missing = [j for j in self.joint_names if j not in spec.default_q_rad]
        if missing:
            raise ConfigError(f"{what}: joints.default_q_rad lacks policy joint(s) "
                              f"{', '.join(missing)} (the default pose is part of the "
                              f"policy's contract: name every joint)")
        self.default_q = robot.default_q.copy()
        for name, q in spec.default_q_rad.items():
            i = robot.joint_index(name)
            if not robot.q_min[i] <= q <= robot.q_max[i]:
                raise ConfigError(f"{what}: joints.default_q_rad.{name} = {q}: outside the "
                                  f"joint's range [{robot.q_min[i]:.4g}, {robot.q_max[i]:.4g}]")
            self.default_q[i] = q
        self.kp_nm_per_rad = robot.kp.copy()
        self.kd_nm_s_per_rad = robot.kd.copy()
        self.kp_nm_per_rad[self._idx] = kp
        self.kd_nm_s_per_rad[self._idx] = kd
        self._q0 = self.default_q[self._idx]
        self.n_feet = 0 if spec.phase is None else len(spec.phase.offsets_rad)
        self.ref = None if spec.ahead_ticks is None else ReferenceTerms(spec.ahead_ticks,
                                                                        self._idx)
        self._zero = self._zero_masks(spec.terms + spec.tail, what)
        self._layout = self._build_layout(n, spec.ordered_terms)
        self._tail = self._build_layout(n, spec.tail)
        self.frame_dim = sum(d for _, d, _, _ in self._layout)
        tail_dim = sum(d for _, d, _, _ in self._tail)
        if spec.frame_history:
            self.obs_dim = self.frame_dim * (1 + spec.frame_history) + tail_dim
        else:
            self.obs_dim = sum(d * spec.history_length for _, d, _, _ in self._layout) + tail_dim
        self._check_io(n, what)
        self._obs = np.zeros((1, self.obs_dim), dtype=np.float32)
        self._hist = {name: np.zeros((spec.history_length, d)) for name, d, _, _ in self._layout}
        self._frames = np.zeros((spec.frame_history, self.frame_dim))  # oldest first
        self._frame = np.zeros(self.frame_dim)
        self._roll_pitch = np.zeros(2)
        self._anchor = np.zeros(6)
        self._action = np.zeros(n)  # the fed-back action
        self._q_out = self.default_q.copy()
        self.phase = np.zeros(self.n_feet)
        self._cmd_lo = np.array([r[0] for r in spec.command_ranges])
        self._cmd_hi = np.array([r[1] for r in spec.command_ranges])
        self._standing = False
        self._batches = self.batches
        self.reset()

    # ------------------------------------------------------------------ load-time checks

    def _metadata_list(self, key: str | None, meta: dict[str, str], what: str) -> list | None:
        if key is None:
            return None
        if self.spec.metadata_encoding == "none":
            raise ConfigError(f"{what}: model.metadata_encoding is none but joints reads "
                              f"metadata key {key!r}")
        if key not in meta:
            raise ConfigError(f"{what}: the ONNX metadata has no {key!r}; it has "
                              f"{', '.join(sorted(meta)) or 'nothing'}")
        return _decode(meta[key], self.spec.metadata_encoding, key, what)

    def _gain(self, listed: tuple[float, ...] | None, key: str | None, meta: dict[str, str],
              n: int, field: str, what: str) -> np.ndarray:
        values = list(listed) if listed is not None else self._metadata_list(key, meta, what)
        try:
            arr = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{what}: {field} holds non-numbers") from None
        if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ConfigError(f"{what}: {field} must be {n} finite numbers >= 0 (one per "
                              f"policy joint), got shape {arr.shape}")
        return arr

    def _zero_masks(self, terms: tuple[ObsTerm, ...], what: str) -> dict[str, np.ndarray]:
        """Per term, the policy-order positions its ``zero_joints`` name."""
        out = {}
        for t in terms:
            if not t.zero_joints:
                continue
            bad = [j for j in t.zero_joints if j not in self.joint_names]
            if bad:
                raise ConfigError(f"{what}: observation term {t.name}: zero_joints names "
                                  f"{', '.join(bad)}, not a joint of the policy; valid: "
                                  f"{', '.join(self.joint_names)}")
            out[t.name] = np.array([self.joint_names.index(j) for j in t.zero_joints])
        return out

    @property
    def goal_offsets(self) -> tuple[int, ...]:
        """The reference window a tracking policy reads (ticks ahead of now); ``()`` for a
        policy without reference terms."""
        return () if self.ref is None else self.ref.offsets

    def _build_layout(self, n: int, terms: tuple[ObsTerm, ...]
                      ) -> list[tuple[str, int, float, float | None]]:
        out = []
        for t in terms:
            d = TERM_DIMS[t.name]
            dim = n if d is None else (self.n_feet if d == 0 else d)
            out.append((t.name, dim, t.scale, t.clip))
        return out

    def _check_io(self, n: int, what: str) -> None:
        inputs = {i.name: i.shape for i in self._session.get_inputs()}
        outputs = {o.name: o.shape for o in self._session.get_outputs()}
        s = self.spec
        if s.input_name not in inputs:
            raise ConfigError(f"{what}: model.input = {s.input_name!r}; the model's inputs "
                              f"are {', '.join(inputs)}")
        if s.output_name not in outputs:
            raise ConfigError(f"{what}: model.output = {s.output_name!r}; the model's outputs "
                              f"are {', '.join(outputs)}")
        width = inputs[s.input_name][-1]
        if isinstance(width, int) and width != self.obs_dim:
            terms = ", ".join(f"{name} {d}" for name, d, _, _ in self._layout)
            raise ConfigError(f"{what}: the observation terms make {self.obs_dim} values "
                              f"({terms}; history {s.history_length}), the model's "
                              f"{s.input_name!r} takes {width}")
        out_w = outputs[s.output_name][-1]
        if isinstance(out_w, int) and out_w != n:
            raise ConfigError(f"{what}: {s.output_name!r} gives {out_w} actions for {n} "
                              f"policy joints")

    # ------------------------------------------------------------------ per tick

    def reset(self) -> None:
        """Forget the previous action, the history and the phase (a new engagement)."""
        self._action[:] = 0.0
        for h in self._hist.values():
            h[:] = 0.0
        self._frames[:] = 0.0
        if self.spec.phase is not None:
            self.phase[:] = self.spec.phase.offsets_rad
        self._standing = False

    def _advance_phase(self, cmd: np.ndarray) -> None:
        ph = self.spec.phase
        if ph is None:
            return
        self.phase += 2.0 * np.pi * self.robot.control_dt_s / ph.period_s
        self.phase[:] = np.fmod(self.phase + np.pi, 2.0 * np.pi) - np.pi
        if np.linalg.norm(cmd[:2]) < ph.stand_threshold and abs(cmd[2]) < ph.stand_threshold:
            self.phase[:] = ph.stand_phase_rad  # standing: both feet on the same phase
            self._standing = True
        elif self._standing:
            self.phase[:] = ph.offsets_rad  # starting to move: the gait starts afresh
            self._standing = False

    def _term(self, name: str, state: RobotState, root: RootPose | None,
              cmd: np.ndarray) -> np.ndarray:
        if name == "base_ang_vel":
            return state.gyro_rad_s
        if name == "projected_gravity":
            return math3d.rotate(math3d.conj(state.imu_quat_wxyz), GRAVITY_W)
        if name == "base_lin_vel":
            if root is None:
                raise ConfigError(f"policy {self.spec.name!r}: base_lin_vel needs a root "
                                  f"velocity estimate; this backend gives none")
            return math3d.rotate(math3d.conj(state.imu_quat_wxyz), root.lin_vel_m_s)
        if name == "command_lin_vel":
            return cmd[:2]
        if name == "command_ang_vel":
            return cmd[2:3]
        if name == "velocity_command":
            return cmd
        if name == "dof_pos":
            return state.q_rad[self._idx] - self._q0
        if name == "dof_vel":
            return state.dq_rad_s[self._idx]
        if name == "actions":
            return self._action
        if name == "sin_phase":
            return np.sin(self.phase)
        if name == "cos_phase":
            return np.cos(self.phase)
        if name == "base_roll_pitch":
            return roll_pitch(state.imu_quat_wxyz, self._roll_pitch)
        ref = self.ref
        assert ref is not None, name  # the spec parser requires reference: for ref_* terms
        if name == "ref_root_lin_vel_xy":
            return ref.lin_vel_b[:2]
        if name == "ref_root_lin_vel":
            return ref.lin_vel_b
        if name == "ref_root_height":
            return ref.height
        if name == "ref_roll_pitch":
            return ref.roll_pitch
        if name == "ref_yaw_rate":
            return ref.ang_vel_b[2:3]
        if name == "ref_root_ang_vel":
            return ref.ang_vel_b
        if name == "ref_dof_pos":
            return ref.dof_pos
        if name == "ref_dof_vel":
            return ref.dof_vel
        if name == "ref_anchor_ori_6d":
            anchor_ori_6d(state.imu_quat_wxyz, ref.quat_wxyz, self._anchor)
            return self._anchor
        raise AssertionError(name)  # the spec parser admits only TERM_DIMS

    def _value(self, name: str, scale: float, clip: float | None, state: RobotState,
               root: RootPose | None, cmd: np.ndarray) -> np.ndarray:
        value = self._term(name, state, root, cmd) * scale
        if clip is not None:  # np.minimum / np.maximum: np.clip's overhead, per term
            value = np.maximum(np.minimum(value, clip), -clip)
        zero = self._zero.get(name)
        if zero is not None:
            value[zero] = 0.0
        return value

    def observe(self, state: RobotState, root: RootPose | None, cmd: np.ndarray) -> np.ndarray:
        """The observation row ``(1, obs_dim)`` float32 (a view of the preallocated buffer).
        Per-term history: each term's last ``history_length`` values, oldest first,
        zero-padded at the start (holosoma's layout). Whole-frame history: this tick's
        frame, the ``frame_history`` previous frames oldest first (zeros before the first),
        then the tail terms (TWIST2's layout). A tracking policy's :attr:`ref` is updated
        from the window before (:meth:`step_staged`)."""
        if self.spec.frame_history:
            col = self._observe_frames(state, root, cmd)
        else:
            col = 0
            for name, _dim, scale, clip in self._layout:
                h = self._hist[name]
                h[:-1] = h[1:]
                h[-1] = self._value(name, scale, clip, state, root, cmd)
                n = h.size
                self._obs[0, col:col + n] = h.ravel()
                col += n
        for name, dim, scale, clip in self._tail:
            self._obs[0, col:col + dim] = self._value(name, scale, clip, state, root, cmd)
            col += dim
        return self._obs

    def _observe_frames(self, state: RobotState, root: RootPose | None,
                        cmd: np.ndarray) -> int:
        frame, col = self._frame, 0
        for name, dim, scale, clip in self._layout:
            frame[col:col + dim] = self._value(name, scale, clip, state, root, cmd)
            col += dim
        hist = self._frames
        self._obs[0, :col] = frame
        self._obs[0, col:col + hist.size] = hist.ravel()
        hist[:-1] = hist[1:]
        hist[-1] = frame
        return col + hist.size

    def infer(self, obs: np.ndarray) -> np.ndarray:
        """The bare network call: observation rows ``(1, obs_dim)`` → raw actions."""
        return self._session.run([self.spec.output_name], {self.spec.input_name: obs})[0]

    def infer_batch(self, obs: np.ndarray) -> np.ndarray:
        """``B`` observation rows ``(B, 1, obs_dim)`` in one call → ``(B, 1, n)``; only for
        a model whose input takes a batch (:attr:`batches`)."""
        raw = self.infer(obs.reshape(obs.shape[0], -1))
        return np.asarray(raw).reshape(obs.shape[0], 1, -1)

    @property
    def batches(self) -> bool:
        """Whether the model's input takes more than one row (holosoma's is fixed at 1)."""
        first = next(i for i in self._session.get_inputs() if i.name == self.spec.input_name)
        return not (first.shape and first.shape[0] == 1)

    def __deepcopy__(self, memo: dict) -> OnnxPolicy:
        """A copy with its own history, phase and buffers that shares the ONNX session
        (and the spec and robot config): a batched engine runs one policy per episode."""
        clone = object.__new__(type(self))
        memo[id(self)] = clone
        for name, value in self.__dict__.items():
            clone.__dict__[name] = value if name in ("_session", "spec", "robot") \
                else copy.deepcopy(value, memo)
        return clone

    def step(self, state: RobotState, root: RootPose | None, cmd: np.ndarray,
             goals_w: np.ndarray | None = None) -> np.ndarray:
        """Joint targets ``(n_joints,)`` in SDK order for the velocity command ``cmd``
        ``[vx, vy, wz]`` (clipped into the spec's command ranges) and, for a tracking policy,
        the reference window ``goals_w`` ``(len(goal_offsets), 36)`` at :attr:`goal_offsets`."""
        return run_staged(self.step_staged(state, root, cmd, goals_w))

    def step_staged(self, state: RobotState, root: RootPose | None, cmd: np.ndarray,
                    goals_w: np.ndarray | None = None) -> Staged:
        """:meth:`step` split at its network call (:class:`~rbfm_sdk.interfaces.Infer`)."""
        if self.ref is not None:
            if goals_w is None:
                raise ConfigError(f"policy {self.spec.name!r} tracks a reference: step needs "
                                  f"its window (goals_w at {self.goal_offsets})")
            self.ref.update(goals_w)
        c = np.minimum(np.maximum(cmd, self._cmd_lo), self._cmd_hi)
        self._advance_phase(c)
        obs = self.observe(state, root, c)
        raw = yield Infer(self._session, self.infer, (obs,),
                          self.infer_batch if self._batches else None)
        lim = self.spec.action_clip
        a = np.maximum(np.minimum(np.asarray(raw, dtype=np.float64).reshape(-1), lim), -lim)
        scaled = a * self._scale
        feedback = self.spec.action_feedback
        if feedback == "raw":  # TWIST2: the network's output before the clip
            self._action[:] = np.asarray(raw, dtype=np.float64).reshape(-1)
        else:
            self._action[:] = a if feedback == "clipped" else scaled
        self._q_out[self._idx] = self._q0 + scaled
        return self._q_out
