"""The emulator's G1 against an independent forward kinematics of the published rev_1_0 tree.

The table below is typed in from the public description (unitree_rl_gym
g1_29dof_rev_1_0.xml), independently of firmware_configs/g1_29dof_bodies.yaml, so a typo in
the YAML or a frame error in the builder shows up as an FK mismatch.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from rbfm_sdk.g1_model import FREE_JOINT, IMU_SITE, TORSO_IMU_SITE, build_model

# body, parent, pos (parent frame), quat wxyz, hinge axis
REV_1_0 = [
    ("left_hip_pitch_link", "pelvis", (0, 0.064452, -0.1027), (1, 0, 0, 0), (0, 1, 0)),
    ("left_hip_roll_link", "left_hip_pitch_link", (0, 0.052, -0.030465),
     (0.996179, 0, -0.0873386, 0), (1, 0, 0)),
    ("left_hip_yaw_link", "left_hip_roll_link", (0.025001, 0, -0.12412), (1, 0, 0, 0), (0, 0, 1)),
    ("left_knee_link", "left_hip_yaw_link", (-0.078273, 0.0021489, -0.17734),
     (0.996179, 0, 0.0873386, 0), (0, 1, 0)),
    ("left_ankle_pitch_link", "left_knee_link", (0, -9.4445e-05, -0.30001), (1, 0, 0, 0),
     (0, 1, 0)),
    ("left_ankle_roll_link", "left_ankle_pitch_link", (0, 0, -0.017558), (1, 0, 0, 0), (1, 0, 0)),
    ("right_hip_pitch_link", "pelvis", (0, -0.064452, -0.1027), (1, 0, 0, 0), (0, 1, 0)),
    ("right_hip_roll_link", "right_hip_pitch_link", (0, -0.052, -0.030465),
     (0.996179, 0, -0.0873386, 0), (1, 0, 0)),
    ("right_hip_yaw_link", "right_hip_roll_link", (0.025001, 0, -0.12412), (1, 0, 0, 0),
     (0, 0, 1)),
    ("right_knee_link", "right_hip_yaw_link", (-0.078273, -0.0021489, -0.17734),
     (0.996179, 0, 0.0873386, 0), (0, 1, 0)),
    ("right_ankle_pitch_link", "right_knee_link", (0, 9.4445e-05, -0.30001), (1, 0, 0, 0),
     (0, 1, 0)),
    ("right_ankle_roll_link", "right_ankle_pitch_link", (0, 0, -0.017558), (1, 0, 0, 0),
     (1, 0, 0)),
    ("waist_yaw_link", "pelvis", (0, 0, 0), (1, 0, 0, 0), (0, 0, 1)),
    ("waist_roll_link", "waist_yaw_link", (-0.0039635, 0, 0.044), (1, 0, 0, 0), (1, 0, 0)),
    ("torso_link", "waist_roll_link", (0, 0, 0), (1, 0, 0, 0), (0, 1, 0)),
    ("left_shoulder_pitch_link", "torso_link", (0.0039563, 0.10022, 0.24778),
     (0.990264, 0.139201, 1.38722e-05, -9.86868e-05), (0, 1, 0)),
    ("left_shoulder_roll_link", "left_shoulder_pitch_link", (0, 0.038, -0.013831),
     (0.990268, -0.139172, 0, 0), (1, 0, 0)),
    ("left_shoulder_yaw_link", "left_shoulder_roll_link", (0, 0.00624, -0.1032), (1, 0, 0, 0),
     (0, 0, 1)),
    ("left_elbow_link", "left_shoulder_yaw_link", (0.015783, 0, -0.080518), (1, 0, 0, 0),
     (0, 1, 0)),
    ("left_wrist_roll_link", "left_elbow_link", (0.1, 0.00188791, -0.01), (1, 0, 0, 0),
     (1, 0, 0)),
    ("left_wrist_pitch_link", "left_wrist_roll_link", (0.038, 0, 0), (1, 0, 0, 0), (0, 1, 0)),
    ("left_wrist_yaw_link", "left_wrist_pitch_link", (0.046, 0, 0), (1, 0, 0, 0), (0, 0, 1)),
    ("right_shoulder_pitch_link", "torso_link", (0.0039563, -0.10021, 0.24778),
     (0.990264, -0.139201, 1.38722e-05, 9.86868e-05), (0, 1, 0)),
    ("right_shoulder_roll_link", "right_shoulder_pitch_link", (0, -0.038, -0.013831),
     (0.990268, 0.139172, 0, 0), (1, 0, 0)),
    ("right_shoulder_yaw_link", "right_shoulder_roll_link", (0, -0.00624, -0.1032),
     (1, 0, 0, 0), (0, 0, 1)),
    ("right_elbow_link", "right_shoulder_yaw_link", (0.015783, 0, -0.080518), (1, 0, 0, 0),
     (0, 1, 0)),
    ("right_wrist_roll_link", "right_elbow_link", (0.1, -0.00188791, -0.01), (1, 0, 0, 0),
     (1, 0, 0)),
    ("right_wrist_pitch_link", "right_wrist_roll_link", (0.038, 0, 0), (1, 0, 0, 0), (0, 1, 0)),
    ("right_wrist_yaw_link", "right_wrist_pitch_link", (0.046, 0, 0), (1, 0, 0, 0), (0, 0, 1)),
]
MASSES_KG = [3.813, 1.35, 1.52, 1.702, 1.932, 0.074, 0.608, 1.35, 1.52, 1.702, 1.932, 0.074,
             0.608, 0.214, 0.086, 7.818, 0.718, 0.643, 0.734, 0.6, 0.085445, 0.48405, 0.254576,
             0.718, 0.643, 0.734, 0.6, 0.085445, 0.48405, 0.254576]
SDK_ORDER = [
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint", "left_knee_joint",
    "left_ankle_pitch_joint", "left_ankle_roll_joint", "right_hip_pitch_joint",
    "right_hip_roll_joint", "right_hip_yaw_joint", "right_knee_joint", "right_ankle_pitch_joint",
    "right_ankle_roll_joint", "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint",
    "left_wrist_yaw_joint", "right_shoulder_pitch_joint", "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint", "right_elbow_joint", "right_wrist_roll_joint",
    "right_wrist_pitch_joint", "right_wrist_yaw_joint",
]


def _rot(q_wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _axis_angle(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k  # Rodrigues


def reference_fk(root_pos, root_quat, q) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World (position, rotation matrix) of every link origin, q in SDK order."""
    frames = {"pelvis": (np.asarray(root_pos, float), _rot(root_quat))}
    for i, (body, parent, pos, quat, axis) in enumerate(REV_1_0):
        p_parent, r_parent = frames[parent]
        r = r_parent @ _rot(quat) @ _axis_angle(axis, q[i])
        frames[body] = (p_parent + r_parent @ np.asarray(pos, float), r)
    return frames


@pytest.fixture(scope="module")
def model(robot):
    return build_model(robot)


def test_every_link_origin_matches_the_published_tree(model, robot):
    rng = np.random.default_rng(7)
    data = mujoco.MjData(model)
    worst_pos, worst_rot = 0.0, 0.0
    for _ in range(10):
        q = rng.uniform(robot.q_min, robot.q_max)
        root_pos = rng.uniform(-1, 1, 3)
        root_quat = rng.normal(size=4)
        root_quat /= np.linalg.norm(root_quat)
        data.qpos[:] = np.concatenate([root_pos, root_quat, q])
        mujoco.mj_kinematics(model, data)
        for body, (p, r) in reference_fk(root_pos, root_quat, q).items():
            bid = model.body(body).id
            worst_pos = max(worst_pos, float(np.linalg.norm(data.xpos[bid] - p)))
            worst_rot = max(worst_rot, float(np.abs(data.xmat[bid].reshape(3, 3) - r).max()))
    assert worst_pos < 2e-3  # the bound; in practice ~1e-12
    assert worst_pos < 1e-9 and worst_rot < 1e-9


def test_total_mass_and_per_body_masses(model):
    assert model.body_subtreemass[model.body("pelvis").id] == pytest.approx(33.341, abs=1e-3)
    names = ["pelvis"] + [row[0] for row in REV_1_0]
    masses = [model.body_mass[model.body(n).id] for n in names]
    np.testing.assert_allclose(masses, MASSES_KG, rtol=1e-9)


def test_joint_order_is_sdk_order_is_config_order(model, robot):
    names = [model.joint(i).name for i in range(model.njnt)]
    assert names[0] == FREE_JOINT
    assert names[1:] == SDK_ORDER == list(robot.joint_names)
    assert [model.joint(model.actuator_trnid[i, 0]).name for i in range(model.nu)] == SDK_ORDER


def test_passive_joint_parameters_and_torque_limits_come_from_the_config(model, robot):
    dof = model.jnt_dofadr[1:]
    np.testing.assert_allclose(model.dof_armature[dof], robot.array("armature_kg_m2"))
    np.testing.assert_allclose(model.dof_frictionloss[dof], robot.array("frictionloss_nm"))
    # joint damping = the motor's own viscous loss + the driver's kd (see g1_model)
    np.testing.assert_allclose(model.dof_damping[dof],
                               robot.array("damping_nm_s_per_rad") + robot.kd)
    np.testing.assert_allclose(model.actuator_biasprm[:, :3],
                               np.stack([0 * robot.kp, -robot.kp, 0 * robot.kp], 1))
    np.testing.assert_allclose(model.jnt_range[1:], np.stack([robot.q_min, robot.q_max], 1))
    assert np.all(model.jnt_limited[1:] == 1)
    np.testing.assert_allclose(model.actuator_forcerange, np.stack([-robot.tau_max,
                                                                     robot.tau_max], 1))
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_imu_sites_and_sensor_layout(model):
    np.testing.assert_allclose(model.site(IMU_SITE).pos, [0.04525, 0, -0.08339])
    assert model.body(model.site(IMU_SITE).bodyid[0]).name == "pelvis"
    np.testing.assert_allclose(model.site(TORSO_IMU_SITE).pos, [-0.03959, -0.00224, 0.14792])
    assert model.body(model.site(TORSO_IMU_SITE).bodyid[0]).name == "torso_link"
    names = [model.sensor(i).name for i in range(model.nsensor)]
    assert names[:29] == [f"{n}_pos" for n in SDK_ORDER]
    assert names[29:58] == [f"{n}_vel" for n in SDK_ORDER]
    assert names[58:87] == [f"{n}_tau" for n in SDK_ORDER]
    assert names[87:90] == ["imu_quat", "imu_gyro", "imu_acc"]


def _contacts(model, data) -> list[tuple[str, str]]:
    return [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[:data.ncon]]


@pytest.mark.parametrize("pose", ["default", "zero"])
def test_standing_pose_touches_the_floor_with_the_soles_only(model, robot, pose):
    """Feet flat at the config's initial pelvis height: 8 sole contacts, no self-contact."""
    data = mujoco.MjData(model)
    q = robot.default_q if pose == "default" else np.zeros(robot.n_joints)
    # zero pose: the fact sheet gives 0.7919 (rounded up; the soles touch at 0.79186)
    height = robot.initial_root_pos_m[2] if pose == "default" else 0.7918
    data.qpos[:] = np.concatenate([[0, 0, height], [1, 0, 0, 0], q])
    mujoco.mj_forward(model, data)
    contacts = _contacts(model, data)
    assert len(contacts) == 8 and all(a == "floor" and "sole" in b for a, b in contacts)
    assert max(abs(c.dist) for c in data.contact[:data.ncon]) < 2e-4  # flat, 0.2 mm


def test_an_arm_swung_into_the_body_collides(model, robot):
    data = mujoco.MjData(model)
    q = robot.default_q.copy()
    q[robot.joint_index("left_shoulder_roll_joint")] = -1.5  # across the chest
    q[robot.joint_index("left_elbow_joint")] = 0.0
    data.qpos[:] = np.concatenate([[0, 0, 2.0], [1, 0, 0, 0], q])  # in the air
    mujoco.mj_forward(model, data)
    assert any("left_" in a + b and ("torso" in a + b or "pelvis" in a + b)
               for a, b in _contacts(model, data))
