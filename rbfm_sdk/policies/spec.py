"""The observation/action contract of an RL policy, as data (one YAML file per policy).

A spec says everything an ONNX locomotion or tracking policy exported by unitree_rl_lab,
mjlab, BeyondMimic or holosoma needs from the robot, so that bringing your own policy means
writing a YAML file, not code (see ``docs/policies.md``)::

    name, description
    source:   package + resource (an installed package's file), path (beside the spec), or
              env + get (a file the user supplies: ``--tracker-model PATH`` or the named
              environment variable; ``get`` says where to download it); sha256 of the model
              file (checked at load)
    model:    input / output tensor names; metadata_encoding json | csv | none
    rate_hz:  the policy's control rate (the loop's: 50)
    joints:   names (policy order) or names_metadata; kp / kd as lists or *_metadata keys;
              default_q_rad: every policy joint by name (the pose actions are relative to)
    observation: order (listed | alphabetical), history_length (per term), terms
              [{name, scale, clip, zero_joints}]; or frame_history N: the whole frame of
              terms now, then the N previous frames oldest first, then the tail terms once
    reference: ahead_ticks (the reference frame the ref_* terms read, ticks ahead of now;
              velocities by central differences around it)
    phase:    period_s, offsets_rad (one per foot), stand_threshold, stand_phase_rad
    action:   scale (one number) or scale_metadata (a key: one per policy joint), clip,
              feedback (raw | clipped | scaled)
    command:  (velocity policies) vx_m_s, vy_m_s, wz_rad_s ranges (commands are clipped into
              them); optional
              follow_gain [vx, vy, wz]: what the policy is sent per unit of reference twist
              when it follows a reference (the inverse of how much of a command it walks)

Term names are a fixed vocabulary (:data:`TERM_DIMS`); a term the SDK does not know is an
error naming the valid ones, never a silently zero-filled input.
"""

from __future__ import annotations

import importlib.resources
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rbfm_sdk.config import ConfigTable, read_yaml
from rbfm_sdk.errors import ConfigError

SPEC_DIR = Path(__file__).resolve().parent / "specs"

# The observation vocabulary: name → dim (``None``: the policy's joint count).
TERM_DIMS: dict[str, int | None] = {
    "base_ang_vel": 3,  # pelvis gyro, body frame (rad/s)
    "base_lin_vel": 3,  # pelvis linear velocity, body frame (m/s): needs a root estimate
    "projected_gravity": 3,  # gravity direction [0, 0, -1] in the pelvis frame
    "command_lin_vel": 2,  # [vx, vy] heading frame (m/s)
    "command_ang_vel": 1,  # [wz] (rad/s)
    "velocity_command": 3,  # [vx, vy, wz] in one term (mjlab, unitree_rl_lab)
    "dof_pos": None,  # q − default_q, policy order
    "dof_vel": None,  # dq, policy order
    "actions": None,  # the previous action (see action.feedback)
    "sin_phase": 0,  # one per foot: len(phase.offsets_rad)
    "cos_phase": 0,
    "base_roll_pitch": 2,  # measured pelvis roll, pitch (rad; Z-Y-X Euler of the IMU quat)
    # the reference (rbfm_sdk.policies.reference_terms): its frame ``reference.ahead_ticks``
    # ahead of now, velocities by central differences of the window around it
    "ref_root_lin_vel_xy": 2,  # reference root velocity [vx, vy] in its own root frame (m/s)
    "ref_root_lin_vel": 3,  # the same, all three axes
    "ref_root_height": 1,  # reference pelvis height above the floor (m)
    "ref_roll_pitch": 2,  # reference root roll, pitch (rad)
    "ref_yaw_rate": 1,  # reference root angular velocity about its own z (rad/s)
    "ref_root_ang_vel": 3,  # reference root angular velocity in its own root frame (rad/s)
    "ref_dof_pos": None,  # reference joint positions (absolute), policy order
    "ref_dof_vel": None,  # reference joint velocities, policy order
    "ref_anchor_ori_6d": 6,  # reference root orientation in the measured root frame: the
    # first two columns of its rotation matrix, row by row (BeyondMimic's motion_anchor_ori_b)
}
COMMAND_TERMS = frozenset({"command_lin_vel", "command_ang_vel", "velocity_command"})
JOINT_TERMS = frozenset(k for k, d in TERM_DIMS.items() if d is None)
ORDERS = ("listed", "alphabetical")
ENCODINGS = ("json", "csv", "none")
FEEDBACKS = ("raw", "clipped", "scaled")
NO_COMMAND = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))  # a policy with no command terms


def is_reference_term(name: str) -> bool:
    """Whether a term reads the reference window (and so needs ``reference.ahead_ticks``)."""
    return name.startswith("ref_")


@dataclass(frozen=True, kw_only=True)
class ObsTerm:
    name: str
    scale: float = 1.0
    clip: float | None = None
    zero_joints: tuple[str, ...] = ()  # a joint term's entries sent as 0 (by joint name)


@dataclass(frozen=True, kw_only=True)
class PhaseClock:
    """A gait clock per foot (paper-independent: holosoma's and unitree_rl_gym's)."""

    period_s: float
    offsets_rad: tuple[float, ...]
    stand_threshold: float
    stand_phase_rad: float


@dataclass(frozen=True, kw_only=True)
class PolicySpec:
    """A parsed, validated spec (:func:`load_spec`). Joint-indexed fields are by name or
    in policy order; :class:`~rbfm_sdk.policies.onnx_policy.OnnxPolicy` maps them."""

    name: str
    description: str
    source_file: str  # the spec's own path (for messages)
    package: str | None
    distribution: str | None
    resource: str | None
    path: str | None
    sha256: str
    license: str
    input_name: str
    output_name: str
    metadata_encoding: str
    rate_hz: float
    joint_names: tuple[str, ...] | None
    names_metadata: str | None
    kp: tuple[float, ...] | None
    kp_metadata: str | None
    kd: tuple[float, ...] | None
    kd_metadata: str | None
    default_q_rad: dict[str, float]
    order: str
    history_length: int
    terms: tuple[ObsTerm, ...]
    phase: PhaseClock | None
    action_scale: float
    action_clip: float
    action_feedback: str
    command_ranges: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    follow_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    env: str | None = None  # a user-supplied model: the environment variable naming it
    get: str | None = None  # ... and where to download it (said when it is missing)
    frame_history: int = 0  # whole-frame history: previous frames after the current one
    tail: tuple[ObsTerm, ...] = ()  # terms after the frame history, once
    ahead_ticks: int | None = None  # the reference frame the ref_* terms read
    action_scale_metadata: str | None = None  # per-joint scales from the ONNX metadata

    def with_model(self, path: str | Path) -> PolicySpec:
        """This spec reading its model from ``path`` (the user's copy; still sha256-checked)."""
        return replace(self, path=str(Path(path).expanduser().resolve()), package=None,
                       resource=None)

    def model_path(self) -> Path:
        """The model file: a path (beside the spec unless absolute), the file named by the
        spec's environment variable, or an installed package's resource."""
        if self.path is not None:
            p = Path(self.path)
            return p if p.is_absolute() else Path(self.source_file).parent / p
        if self.env is not None:
            value = os.environ.get(self.env)
            if not value:
                raise ConfigError(
                    f"policy {self.name!r}: its model file is not shipped with the SDK; get "
                    f"it from {self.get} and pass --tracker-model PATH (or set {self.env}="
                    f"PATH); its sha256 must be {self.sha256}")
            return Path(value).expanduser()
        assert self.package is not None and self.resource is not None
        try:
            root = importlib.resources.files(self.package)
        except ModuleNotFoundError:
            raise ConfigError(
                f"policy {self.name!r}: package {self.package!r} is not installed; install it "
                f"with `pip install --no-deps {self.distribution or self.package}` "
                f"(the SDK's requirements-experts.txt pins it with its hash)") from None
        return Path(str(root.joinpath(self.resource)))

    @property
    def ordered_terms(self) -> tuple[ObsTerm, ...]:
        if self.order == "alphabetical":
            return tuple(sorted(self.terms, key=lambda t: t.name))
        return self.terms


def available_specs() -> list[str]:
    """Names of the policies shipped with the SDK."""
    return sorted(p.stem.replace("_", "-") for p in SPEC_DIR.glob("*.yaml"))


def load_spec(name_or_path: str | Path) -> PolicySpec:
    """A shipped spec by name (``holosoma-loco``) or a YAML file of your own."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = SPEC_DIR / f"{str(name_or_path).replace('-', '_')}.yaml"
        if not p.is_file():
            raise ConfigError(f"policy {name_or_path!r}: no such policy; shipped: "
                              f"{', '.join(available_specs())}, or give a spec YAML path")
    elif not p.is_file():
        raise ConfigError(f"policy spec {p}: no such file")
    return parse_spec(read_yaml(p), source=str(p))


def parse_spec(raw: Any, *, source: str) -> PolicySpec:
    top = ConfigTable(raw, source, "")
    src = ConfigTable(top.get("source"), source, "source")
    package = _opt_str(src, "package")
    path = _opt_str(src, "path")
    resource = _opt_str(src, "resource")
    env = _opt_str(src, "env")
    get = _opt_str(src, "get")
    if sum(v is not None for v in (package, path, env)) != 1:
        raise ConfigError(f"{source}: source needs exactly one of 'package' (with 'resource'), "
                          f"'path' or 'env' (with 'get': a model the user supplies)")
    if env is not None and get is None:
        raise ConfigError(f"{source}: source.get is missing (where a user downloads the "
                          f"model that {env} names)")
    if package is not None and resource is None:
        raise ConfigError(f"{source}: source.resource is missing (the file inside "
                          f"{package!r})")
    sha = src.str("sha256").lower()
    src.require(len(sha) == 64 and all(c in "0123456789abcdef" for c in sha), "sha256", sha,
                "64 hex digits")
    distribution = _opt_str(src, "distribution")
    license_ = src.str("license")
    src.done()

    model = ConfigTable(top.get("model"), source, "model")
    input_name, output_name = model.str("input"), model.str("output")
    encoding = model.str("metadata_encoding")
    model.require(encoding in ENCODINGS, "metadata_encoding", encoding, f"one of {ENCODINGS}")
    model.done()
    rate = top.positive("rate_hz")

    joints = ConfigTable(top.get("joints"), source, "joints")
    names = _opt_names(joints, "names")
    names_md = _opt_str(joints, "names_metadata")
    if (names is None) == (names_md is None):
        raise ConfigError(f"{source}: joints needs exactly one of 'names' or 'names_metadata'")
    gains: dict[str, tuple[tuple[float, ...] | None, str | None]] = {}
    for g in ("kp", "kd"):
        listed = tuple(joints.vector(g, len(names))) if names and g in joints.raw else None
        md = _opt_str(joints, f"{g}_metadata")
        if (listed is None) == (md is None):
            raise ConfigError(f"{source}: joints needs exactly one of '{g}' (a list in policy "
                              f"order) or '{g}_metadata' (a metadata key)")
        gains[g] = (listed, md)
    default_q = _name_map(joints, "default_q_rad") if "default_q_rad" in joints.raw else {}
    joints.done()

    obs = ConfigTable(top.get("observation"), source, "observation")
    order = obs.str("order")
    obs.require(order in ORDERS, "order", order, f"one of {ORDERS}")
    history = obs.int("history_length")
    obs.require(history >= 1, "history_length", history, ">= 1")
    raw_terms = obs.get("terms")
    if not isinstance(raw_terms, list) or not raw_terms:
        raise ConfigError(f"{source}: observation.terms must be a non-empty list")
    terms = tuple(_term(t, source, f"terms[{i}]") for i, t in enumerate(raw_terms))
    seen = [t.name for t in terms]
    dup = sorted({n for n in seen if seen.count(n) > 1})
    if dup:
        raise ConfigError(f"{source}: observation.terms lists {', '.join(dup)} twice")
    frame_history = obs.int("frame_history") if "frame_history" in obs.raw else 0
    obs.require(frame_history >= 0, "frame_history", frame_history, ">= 0")
    if frame_history and history != 1:
        raise ConfigError(f"{source}: observation.frame_history = {frame_history} stacks whole "
                          f"frames; history_length (per term) must then be 1, got {history}")
    raw_tail = obs.get("tail") if "tail" in obs.raw else []
    if not isinstance(raw_tail, list):
        raise ConfigError(f"{source}: observation.tail must be a list of terms")
    tail = tuple(_term(t, source, f"tail[{i}]") for i, t in enumerate(raw_tail))
    obs.done()
    used = set(seen) | {t.name for t in tail}

    ahead = None
    if "reference" in top.raw:
        ref = ConfigTable(top.get("reference"), source, "reference")
        ahead = ref.int("ahead_ticks")
        ref.require(0 <= ahead <= 20, "ahead_ticks", ahead, "an integer in [0, 20]")
        ref.done()
    ref_terms = sorted(n for n in used if is_reference_term(n))
    if ref_terms and ahead is None:
        raise ConfigError(f"{source}: observation uses {', '.join(ref_terms)} but no "
                          f"reference: section says which frame they read (ahead_ticks)")

    phase = None
    if "phase" in top.raw:
        ph = ConfigTable(top.get("phase"), source, "phase")
        offsets = ph.get("offsets_rad")
        if not isinstance(offsets, list) or not offsets:
            raise ConfigError(f"{source}: phase.offsets_rad must be a list, one per foot")
        phase = PhaseClock(period_s=ph.positive("period_s"),
                           offsets_rad=ph.vector("offsets_rad", len(offsets)),
                           stand_threshold=ph.float("stand_threshold"),
                           stand_phase_rad=ph.float("stand_phase_rad"))
        ph.done()
    if phase is None and {"sin_phase", "cos_phase"} & used:
        raise ConfigError(f"{source}: observation uses sin_phase/cos_phase but no phase: "
                          f"section defines the clock")

    act = ConfigTable(top.get("action"), source, "action")
    scale_md = _opt_str(act, "scale_metadata")
    if (scale_md is None) == ("scale" not in act.raw):
        raise ConfigError(f"{source}: action needs exactly one of 'scale' (a number) or "
                          f"'scale_metadata' (a metadata key, one scale per policy joint)")
    scale = 1.0 if scale_md is not None else act.positive("scale")
    clip = act.positive("clip")
    feedback = act.str("feedback")
    act.require(feedback in FEEDBACKS, "feedback", feedback, f"one of {FEEDBACKS}")
    act.done()

    ranges: tuple[tuple[float, float], ...] = NO_COMMAND
    follow: tuple[float, ...] = (1.0, 1.0, 1.0)
    if "command" in top.raw or COMMAND_TERMS & used:
        cmd = ConfigTable(top.get("command"), source, "command")
        ranges = tuple(_range(cmd, k) for k in ("vx_m_s", "vy_m_s", "wz_rad_s"))
        if "follow_gain" in cmd.raw:
            follow = cmd.vector("follow_gain", 3)
            cmd.require(all(g > 0 for g in follow), "follow_gain", list(follow),
                        "three numbers > 0")
        cmd.done()
    spec = PolicySpec(
        name=top.str("name"), description=top.str("description"), source_file=source,
        package=package, distribution=distribution, resource=resource, path=path, sha256=sha,
        license=license_, input_name=input_name, output_name=output_name,
        metadata_encoding=encoding, rate_hz=rate, joint_names=names, names_metadata=names_md,
        kp=gains["kp"][0], kp_metadata=gains["kp"][1], kd=gains["kd"][0],
        kd_metadata=gains["kd"][1], default_q_rad=default_q, order=order,
        history_length=history, terms=terms, phase=phase, action_scale=scale,
        action_clip=clip, action_feedback=feedback,
        command_ranges=ranges,  # type: ignore[arg-type]  # three (lo, hi) pairs
        follow_gain=follow,  # type: ignore[arg-type]  # three numbers
        env=env, get=get, frame_history=frame_history, tail=tail, ahead_ticks=ahead,
        action_scale_metadata=scale_md)
    top.done()
    return spec


def _opt_str(t: ConfigTable, key: str) -> str | None:
    return t.str(key) if key in t.raw else None


def _opt_names(t: ConfigTable, key: str) -> tuple[str, ...] | None:
    if key not in t.raw:
        return None
    value = t.get(key)
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(f"{t.source}: joints.{key} must be a list of joint names")
    return tuple(value)


def _name_map(t: ConfigTable, key: str) -> dict[str, float]:
    value = t.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"{t.source}: joints.{key} must map joint names to numbers")
    out = {}
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{t.source}: joints.{key}.{k} = {v!r}: expected a finite number")
        out[str(k)] = float(v)
    return out


def _term(raw: Any, source: str, where: str) -> ObsTerm:
    t = ConfigTable(raw, source, f"observation.{where}")
    name = t.str("name")
    if name not in TERM_DIMS:
        raise ConfigError(f"{source}: observation.{where}.name = {name!r}: unknown term; "
                          f"valid: {', '.join(TERM_DIMS)}")
    scale = t.float("scale") if "scale" in raw else 1.0
    clip = t.positive("clip") if "clip" in raw else None
    zero: tuple[str, ...] = ()
    if "zero_joints" in raw:
        value = t.get("zero_joints")
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise ConfigError(f"{source}: observation.{where}.zero_joints must be a list of "
                              f"joint names")
        if name not in JOINT_TERMS:
            raise ConfigError(f"{source}: observation.{where}.zero_joints: {name} is not a "
                              f"per-joint term ({', '.join(sorted(JOINT_TERMS))} are)")
        zero = tuple(value)
    t.done()
    return ObsTerm(name=name, scale=scale, clip=clip, zero_joints=zero)


def _range(t: ConfigTable, key: str) -> tuple[float, float]:
    lo, hi = t.vector(key, 2)
    t.require(lo <= 0.0 <= hi, key, [lo, hi], "[lo, hi] with lo <= 0 <= hi")
    return lo, hi
