"""The project's own G1 29-DoF MJCF, built with :class:`mujoco.MjSpec` from data.

Two tables feed it, one file each, no meshes:

* ``firmware_configs/g1_29dof_bodies.yaml`` — the kinematic tree and rigid-body inertia of
  hardware rev_1_0 (parent, pos, quat wxyz, mass, ipos, iquat, diaginertia, joint axis), the
  four sole contact spheres per foot, the IMU sites and a capsule body envelope;
* ``firmware_configs/g1_29dof.yaml`` via :mod:`rbfm_sdk.config` — joint ranges, armature,
  damping, friction loss and torque limits.

>>> model = build_model(load_robot_config())        # doctest: +SKIP
>>> model.nu, model.opt.timestep                    # 29 PD actuators, 2 ms
(29, 0.002)

Actuator ``i`` (SDK order) is the motor driver's PD law. The stiffness part is an affine
``general`` actuator (gain 1, ``biasprm = [0, −kp, 0]``, so ``ctrl = kp·q* + kd·dq* + tau_ff``);
the ``−kd·dq`` part is joint damping (``dof_damping = damping + kd``), which ``implicitfast``
integrates implicitly in every case. (An actuator bias ``−kd·dq`` loses its implicit term
whenever the force range saturates — MuJoCo 4.0 — and then limit-cycles on the light wrist links
at 2 ms: kd·dt/I ≈ 4 > 2.) The model is built with the config's standby gains and a static
``forcerange = ±tau_max``; the emulator (:mod:`rbfm_sdk.hal.mujoco_backend`) rewrites the
gains per command and shifts the force range by ``kd·dq`` at every physics step, so the
*total* driver torque is clamped to ``±tau_max`` exactly as a motor driver clamps it.

Sensors, in this order (the layout unitree_mujoco's SDK bridge reads): ``jointpos`` ×29,
``jointvel`` ×29, ``jointactuatorfrc`` ×29, then ``imu_quat`` / ``imu_gyro`` / ``imu_acc`` on
``imu_in_pelvis`` and ``secondary_imu_quat`` / ``_gyro`` / ``_acc`` on ``imu_in_torso``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from rbfm_sdk.config import YAML_LOADER, RobotConfig
from rbfm_sdk.errors import ConfigError

if TYPE_CHECKING:
    import mujoco

DEFAULT_BODIES = "g1_29dof_bodies"
DEFAULT_TIMESTEP_S = 0.002  # 500 Hz physics; see rbfm_sdk.hal.mujoco_physics for why
ROOT_BODY = "pelvis"
FREE_JOINT = "floating_base_joint"
IMU_SITE = "imu_in_pelvis"
TORSO_IMU_SITE = "imu_in_torso"
FLOOR = "floor"
KEY_DEFAULT = "default_pose"

# Collision bit masks: a pair collides when (contype_a & conaffinity_b) | (contype_b &
# conaffinity_a). Floor with everything; left leg with right leg; arms with trunk, legs and the
# other arm. Trunk and legs do not collide with each other (their envelopes meet at the hips),
# nor does a limb with itself (consecutive capsules overlap at every joint).
_BIT = {"floor": 1, "trunk": 2, "left_leg": 4, "right_leg": 8, "left_arm": 16, "right_arm": 32}
COLLISION_GROUPS: dict[str, tuple[str, ...]] = {
    "floor": ("trunk", "left_leg", "right_leg", "left_arm", "right_arm"),
    "trunk": ("floor", "left_arm", "right_arm"),
    "left_leg": ("floor", "right_leg", "left_arm", "right_arm"),
    "right_leg": ("floor", "left_leg", "left_arm", "right_arm"),
    "left_arm": ("floor", "trunk", "left_leg", "right_leg", "right_arm"),
    "right_arm": ("floor", "trunk", "left_leg", "right_leg", "left_arm"),
}
SOLE_GROUP = {"left_ankle_roll_link": "left_leg", "right_ankle_roll_link": "right_leg"}


@dataclass(frozen=True, kw_only=True)
class BodySpec:
    """One rigid body of the tree; all vectors in the parent frame, quaternions wxyz."""

    name: str
    parent: str
    joint: str | None  # the hinge that moves this body relative to its parent (None: free)
    axis: tuple[float, float, float] | None
    pos: tuple[float, ...]
    quat: tuple[float, ...]
    mass: float
    ipos: tuple[float, ...]
    iquat: tuple[float, ...]
    diaginertia: tuple[float, ...]


@dataclass(frozen=True, kw_only=True)
class BodyTable:
    """The parsed ``*_bodies.yaml``: bodies in depth-first order, contacts, sites, envelope."""

    source: str
    bodies: tuple[BodySpec, ...]
    sole_radius_m: float
    sole_points_m: tuple[tuple[float, float, float], ...]
    sites: tuple[dict[str, Any], ...]
    collision: tuple[dict[str, Any], ...]

    @property
    def total_mass_kg(self) -> float:
        return float(sum(b.mass for b in self.bodies))


_VEC = {"pos": 3, "quat": 4, "ipos": 3, "iquat": 4, "diaginertia": 3, "axis": 3}
_BODY_KEYS = {"name", "parent", "joint", "mass", *_VEC}


def load_body_table(name_or_path: str | Path = DEFAULT_BODIES) -> BodyTable:
    """Load a shipped body table by name, or a YAML file by path."""
    path = Path(str(name_or_path))
    if path.suffix not in (".yaml", ".yml"):
        path = Path(str(resources.files("rbfm_sdk.firmware_configs") / f"{name_or_path}.yaml"))
    try:
        raw = yaml.load(path.read_text(), Loader=YAML_LOADER)
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read the body table: {exc}") from exc
    return parse_body_table(raw, source=path.name)


def parse_body_table(raw: Any, *, source: str) -> BodyTable:
    """Validate a parsed body table (unknown keys, vector lengths, parents defined first)."""
    if not isinstance(raw, dict) or raw.get("schema_version") != 1:
        raise ConfigError(f"{source}: expected a mapping with schema_version: 1")
    unknown = set(raw) - {"schema_version", "bodies", "sole_spheres", "sites", "collision"}
    if unknown:
        raise ConfigError(f"{source}: unknown top-level key(s) {sorted(unknown)}")
    bodies: list[BodySpec] = []
    for i, item in enumerate(raw.get("bodies") or []):
        bodies.append(_parse_body(i, item, source, {b.name for b in bodies}))
    if not bodies:
        raise ConfigError(f"{source}: bodies must be a non-empty list")
    sole = raw.get("sole_spheres") or {}
    points = tuple(tuple(float(v) for v in p) for p in sole.get("points_m", []))
    if len(points) != 4 or any(len(p) != 3 for p in points):
        raise ConfigError(f"{source}: sole_spheres.points_m must be 4 points of 3 numbers")
    names = {b.name for b in bodies}
    for key in ("sites", "collision"):
        for j, item in enumerate(raw.get(key) or []):
            if item.get("body") not in names:
                raise ConfigError(
                    f"{source}: {key}[{j}].body = {item.get('body')!r} is not a body of the table"
                )
    for j, item in enumerate(raw.get("collision") or []):
        if item.get("group") not in _BIT or item["group"] == "floor":
            raise ConfigError(
                f"{source}: collision[{j}].group = {item.get('group')!r}; "
                f"valid: {', '.join(g for g in _BIT if g != 'floor')}"
            )
    return BodyTable(
        source=source,
        bodies=tuple(bodies),
        sole_radius_m=float(sole.get("radius_m", 0.005)),
        sole_points_m=points,  # type: ignore[arg-type]
        sites=tuple(raw.get("sites") or ()),
        collision=tuple(raw.get("collision") or ()),
    )


def _parse_body(i: int, item: Any, source: str, defined: set[str]) -> BodySpec:
    where = f"{source}: bodies[{i}]" + (f" ({item.get('name')})" if isinstance(item, dict) else "")
    if not isinstance(item, dict):
        raise ConfigError(f"{where}: expected a mapping")
    unknown = set(item) - _BODY_KEYS
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; valid: {sorted(_BODY_KEYS)}")
    if item.get("parent") != "world" and item.get("parent") not in defined:
        raise ConfigError(f"{where}: parent {item.get('parent')!r} is not defined above it")
    vectors: dict[str, tuple[float, ...] | None] = {}
    for key, n in _VEC.items():
        value = item.get(key)
        if key == "axis" and item.get("joint") is None:
            vectors[key] = None
            continue
        if not isinstance(value, list) or len(value) != n:
            raise ConfigError(f"{where}.{key}: expected {n} numbers, got {value!r}")
        vec = tuple(float(v) for v in value)
        if not all(np.isfinite(vec)):
            raise ConfigError(f"{where}.{key} = {value}: not finite")
        vectors[key] = vec
    mass = float(item.get("mass", float("nan")))
    if not mass > 0:
        raise ConfigError(f"{where}.mass = {item.get('mass')!r}: must be > 0")
    return BodySpec(name=str(item["name"]), parent=str(item["parent"]), joint=item.get("joint"),
                    mass=mass, **vectors)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- building


def build_spec(
    robot: RobotConfig,
    table: BodyTable | None = None,
    *,
    timestep_s: float = DEFAULT_TIMESTEP_S,
    floor: bool = True,
) -> mujoco.MjSpec:
    """The G1 (plus a floor scene) as an editable :class:`mujoco.MjSpec`."""
    import mujoco

    table = table if table is not None else load_body_table()
    _check_joint_order(robot, table)
    if not timestep_s > 0:
        raise ConfigError(f"timestep_s = {timestep_s}: must be > 0")
    spec = mujoco.MjSpec()
    spec.modelname = robot.robot_id
    spec.compiler.degree = False  # joint ranges are radians (MjSpec defaults to degrees)
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if floor:
        _add_scene(spec)
    joints = {j.name: j for j in robot.joints}
    frames = {"world": spec.worldbody}
    for b in table.bodies:
        body = frames[b.parent].add_body(
            name=b.name, pos=list(b.pos), quat=list(b.quat), mass=b.mass, ipos=list(b.ipos),
            iquat=list(b.iquat), inertia=list(b.diaginertia), explicitinertial=True,
        )
        frames[b.name] = body
        if b.joint is None:
            body.add_freejoint(name=FREE_JOINT)
        else:
            _add_hinge(body, b, joints[b.joint])
    _add_geoms(spec, frames, table)
    _add_actuators(spec, robot)
    _add_sensors(spec, robot)
    _add_keyframe(spec, robot)
    return spec


def build_model(
    robot: RobotConfig,
    table: BodyTable | None = None,
    *,
    timestep_s: float = DEFAULT_TIMESTEP_S,
    floor: bool = True,
) -> mujoco.MjModel:
    """Compile :func:`build_spec` into an :class:`mujoco.MjModel`."""
    return build_spec(robot, table, timestep_s=timestep_s, floor=floor).compile()


def _check_joint_order(robot: RobotConfig, table: BodyTable) -> None:
    order = tuple(b.joint for b in table.bodies if b.joint is not None)
    if order != robot.joint_names:
        for i, (a, b) in enumerate(zip(order, robot.joint_names, strict=False)):
            if a != b:
                raise ConfigError(
                    f"{table.source}: hinge {i} is {a!r} but {robot.source} joint {i} is {b!r}; "
                    "the body table must list bodies depth-first in SDK joint order"
                )
        raise ConfigError(
            f"{table.source}: {len(order)} hinges, {robot.source} has {robot.n_joints} joints"
        )


def _add_hinge(body: mujoco.MjsBody, b: BodySpec, j: Any) -> None:
    import mujoco

    body.add_joint(
        name=b.joint, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(b.axis or (0, 0, 1)),
        range=[j.q_min_rad, j.q_max_rad], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        armature=j.armature_kg_m2, damping=j.damping_nm_s_per_rad + j.kd_nm_s_per_rad,
        frictionloss=j.frictionloss_nm,
    )


def _mask(group: str) -> tuple[int, int]:
    affinity = 0
    for other in COLLISION_GROUPS[group]:
        affinity |= _BIT[other]
    return _BIT[group], affinity


def _add_geoms(spec: mujoco.MjSpec, frames: dict[str, Any], table: BodyTable) -> None:
    import mujoco

    for body_name, group in SOLE_GROUP.items():
        contype, conaffinity = _mask(group)
        for k, p in enumerate(table.sole_points_m):
            frames[body_name].add_geom(
                name=f"{body_name.split('_')[0]}_sole_{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[table.sole_radius_m, 0, 0], pos=list(p), contype=contype,
                conaffinity=conaffinity, rgba=[0.2, 0.2, 0.2, 1], mass=0,
            )
    for k, c in enumerate(table.collision):
        contype, conaffinity = _mask(c["group"])
        common = dict(name=f"{c['body']}_col{k}", contype=contype, conaffinity=conaffinity,
                      rgba=[0.7, 0.7, 0.75, 1], mass=0)
        if "box" in c:
            frames[c["body"]].add_geom(type=mujoco.mjtGeom.mjGEOM_BOX,
                                       pos=[float(v) for v in c["box"]],
                                       size=[float(v) for v in c["half"]], **common)
            continue
        common["size"] = [float(c["radius"]), 0, 0]
        if "sphere" in c:
            frames[c["body"]].add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE,
                                       pos=[float(v) for v in c["sphere"]], **common)
        else:
            frames[c["body"]].add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                                       fromto=[float(v) for v in c["fromto"]], **common)
    for s in table.sites:
        frames[s["body"]].add_site(name=s["name"], pos=[float(v) for v in s["pos"]],
                                   size=[0.01, 0, 0], rgba=[1, 0, 0, 1])


def _add_scene(spec: mujoco.MjSpec) -> None:
    import mujoco

    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                           rgb1=[0.2, 0.3, 0.4], rgb2=[0.1, 0.15, 0.2])
    mat = spec.add_material(name="grid", texrepeat=[8, 8], reflectance=0.1)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    contype, affinity = _mask("floor")
    spec.worldbody.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                            material="grid", contype=contype, conaffinity=affinity)
    spec.worldbody.add_light(name="sun", pos=[0, 0, 3], dir=[0, 0, -1], castshadow=False)


def _add_actuators(spec: mujoco.MjSpec, robot: RobotConfig) -> None:
    import mujoco

    for j in robot.joints:
        gain = np.zeros(10)
        gain[0] = 1.0
        bias = np.zeros(10)
        bias[1] = -j.kp_nm_per_rad  # the -kd·dq part is joint damping (module docstring)
        spec.add_actuator(
            name=j.name.removesuffix("_joint"), target=j.name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT, gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            gainprm=list(gain), biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=list(bias),
            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            forcerange=[-j.tau_max_nm, j.tau_max_nm],
            ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
        )


def _add_sensors(spec: mujoco.MjSpec, robot: RobotConfig) -> None:
    import mujoco

    s = mujoco.mjtSensor
    for kind, suffix in ((s.mjSENS_JOINTPOS, "pos"), (s.mjSENS_JOINTVEL, "vel"),
                         (s.mjSENS_JOINTACTFRC, "tau")):
        for j in robot.joints:
            spec.add_sensor(name=f"{j.name}_{suffix}", type=kind,
                            objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=j.name)
    for prefix, site in (("imu", IMU_SITE), ("secondary_imu", TORSO_IMU_SITE)):
        for kind, suffix in ((s.mjSENS_FRAMEQUAT, "quat"), (s.mjSENS_GYRO, "gyro"),
                             (s.mjSENS_ACCELEROMETER, "acc")):
            spec.add_sensor(name=f"{prefix}_{suffix}", type=kind,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)


def _add_keyframe(spec: mujoco.MjSpec, robot: RobotConfig) -> None:
    qpos = np.concatenate([robot.initial_root_pos_m, robot.initial_root_quat_wxyz,
                           robot.default_q])
    spec.add_key(name=KEY_DEFAULT, qpos=list(qpos), ctrl=list(robot.kp * robot.default_q))
