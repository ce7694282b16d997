# Unitree G1 29-DoF, hardware rev_1_0: the kinematic tree and rigid-body inertia, as data.
#
# Read by rbfm_sdk.g1_model, which builds the emulator's MJCF from this table plus the joint
# table in g1_29dof.yaml (ranges, armature, damping, frictionloss, torque limits).
#
# Source (public): unitreerobotics/unitree_rl_gym @ 276801e4,
#   resources/robots/g1_description/g1_29dof_rev_1_0.xml (identical numbers in the .urdf),
#   as compiled in the project's G1 fact sheet §1.2 (bodies), §1.3 (joint axes) and §1.5
#   (sole contact spheres, IMU sites). Total mass 33.341 kg.
# Every pos/quat is in the parent body frame; quaternions are w x y z (MuJoCo). The inertia
# is diaginertia in the principal frame rotated by iquat from the body frame, centred at ipos.
# `pos` of the pelvis is the file's initial free-joint position (the emulator places the
# pelvis from g1_29dof.yaml's initial_root_pos_m instead).
#
# collision: primitive geoms only (no meshes) — a plausible envelope designed for this
# project from the link geometry (joint-to-joint segments), not taken from Unitree's meshes.
# `group` selects who collides with whom (see rbfm_sdk.g1_model.COLLISION_GROUPS).
schema_version: 1
bodies:
  - {name: pelvis, parent: world, joint: null, pos: [0, 0, 0.793], quat: [1, 0, 0, 0],
     mass: 3.813, ipos: [0, 0, -0.07605], iquat: [1, 0, -0.000399148, 0],
     diaginertia: [0.010549, 0.0093089, 0.0079184]}
  - {name: left_hip_pitch_link, parent: pelvis, joint: left_hip_pitch_joint, axis: [0, 1, 0],
     pos: [0, 0.064452, -0.1027], quat: [1, 0, 0, 0],
     mass: 1.35, ipos: [0.002741, 0.047791, -0.02606],
     iquat: [0.954862, 0.293964, 0.0302556, 0.030122],
     diaginertia: [0.00181517, 0.00153422, 0.00116212]}
  - {name: left_hip_roll_link, parent: left_hip_pitch_link, joint: left_hip_roll_joint,
     axis: [1, 0, 0], pos: [0, 0.052, -0.030465], quat: [0.996179, 0, -0.0873386, 0],
     mass: 1.52, ipos: [0.029812, -0.001045, -0.087934],
     iquat: [0.977808, -1.97119e-05, 0.205576, -0.0403793],
     diaginertia: [0.00254986, 0.00241169, 0.00148755]}
  - {name: left_hip_yaw_link, parent: left_hip_roll_link, joint: left_hip_yaw_joint,
     axis: [0, 0, 1], pos: [0.025001, 0, -0.12412], quat: [1, 0, 0, 0],
     mass: 1.702, ipos: [-0.057709, -0.010981, -0.15078],
     iquat: [0.600598, 0.15832, 0.223482, 0.751181],
     diaginertia: [0.00776166, 0.00717575, 0.00160139]}
  - {name: left_knee_link, parent: left_hip_yaw_link, joint: left_knee_joint, axis: [0, 1, 0],
     pos: [-0.078273, 0.0021489, -0.17734], quat: [0.996179, 0, 0.0873386, 0],
     mass: 1.932, ipos: [0.005457, 0.003964, -0.12074],
     iquat: [0.923418, -0.0327699, 0.0158246, 0.382067],
     diaginertia: [0.0113804, 0.0112778, 0.00146458]}
  - {name: left_ankle_pitch_link, parent: left_knee_link, joint: left_ankle_pitch_joint,
     axis: [0, 1, 0], pos: [0, -9.4445e-05, -0.30001], quat: [1, 0, 0, 0],
     mass: 0.074, ipos: [-0.007269, 0, 0.011137],
     iquat: [0.603053, 0.369225, 0.369225, 0.603053],
     diaginertia: [1.89e-05, 1.40805e-05, 6.9195e-06]}
  - {name: left_ankle_roll_link, parent: left_ankle_pitch_link, joint: left_ankle_roll_joint,
     axis: [1, 0, 0], pos: [0, 0, -0.017558], quat: [1, 0, 0, 0],
     mass: 0.608, ipos: [0.026505, 0, -0.016425],
     iquat: [-0.000481092, 0.728482, -0.000618967, 0.685065],
     diaginertia: [0.00167218, 0.0016161, 0.000217621]}
  - {name: right_hip_pitch_link, parent: pelvis, joint: right_hip_pitch_joint, axis: [0, 1, 0],
     pos: [0, -0.064452, -0.1027], quat: [1, 0, 0, 0],
     mass: 1.35, ipos: [0.002741, -0.047791, -0.02606],
     iquat: [0.954862, -0.293964, 0.0302556, -0.030122],
     diaginertia: [0.00181517, 0.00153422, 0.00116212]}
  - {name: right_hip_roll_link, parent: right_hip_pitch_link, joint: right_hip_roll_joint,
     axis: [1, 0, 0], pos: [0, -0.052, -0.030465], quat: [0.996179, 0, -0.0873386, 0],
     mass: 1.52, ipos: [0.029812, 0.001045, -0.087934],
     iquat: [0.977808, 1.97119e-05, 0.205576, 0.0403793],
     diaginertia: [0.00254986, 0.00241169, 0.00148755]}
  - {name: right_hip_yaw_link, parent: right_hip_roll_link, joint: right_hip_yaw_joint,
     axis: [0, 0, 1], pos: [0.025001, 0, -0.12412], quat: [1, 0, 0, 0],
     mass: 1.702, ipos: [-0.057709, 0.010981, -0.15078],
     iquat: [0.751181, 0.223482, 0.15832, 0.600598],
     diaginertia: [0.00776166, 0.00717575, 0.00160139]}
  - {name: right_knee_link, parent: right_hip_yaw_link, joint: right_knee_joint, axis: [0, 1, 0],
     pos: [-0.078273, -0.0021489, -0.17734], quat: [0.996179, 0, 0.0873386, 0],
     mass: 1.932, ipos: [0.005457, -0.003964, -0.12074],
     iquat: [0.923439, 0.0345276, 0.0116333, -0.382012],
     diaginertia: [0.011374, 0.0112843, 0.00146452]}
  - {name: right_ankle_pitch_link, parent: right_knee_link, joint: right_ankle_pitch_joint,
     axis: [0, 1, 0], pos: [0, 9.4445e-05, -0.30001], quat: [1, 0, 0, 0],
     mass: 0.074, ipos: [-0.007269, 0, 0.011137],
     iquat: [0.603053, 0.369225, 0.369225, 0.603053],
     diaginertia: [1.89e-05, 1.40805e-05, 6.9195e-06]}
  - {name: right_ankle_roll_link, parent: right_ankle_pitch_link, joint: right_ankle_roll_joint,
     axis: [1, 0, 0], pos: [0, 0, -0.017558], quat: [1, 0, 0, 0],
     mass: 0.608, ipos: [0.026505, 0, -0.016425],
     iquat: [0.000481092, 0.728482, 0.000618967, 0.685065],
     diaginertia: [0.00167218, 0.0016161, 0.000217621]}
  - {name: waist_yaw_link, parent: pelvis, joint: waist_yaw_joint, axis: [0, 0, 1],
     pos: [0, 0, 0], quat: [1, 0, 0, 0],
     mass: 0.214, ipos: [0.003494, 0.000233, 0.018034],
     iquat: [0.289697, 0.591001, -0.337795, 0.672821],
     diaginertia: [0.000163531, 0.000107714, 0.000102205]}
  - {name: waist_roll_link, parent: waist_yaw_link, joint: waist_roll_joint, axis: [1, 0, 0],
     pos: [-0.0039635, 0, 0.044], quat: [1, 0, 0, 0],
     mass: 0.086, ipos: [0, 2.3e-05, 0], iquat: [0.5, 0.5, -0.5, 0.5],
     diaginertia: [8.245e-06, 7.079e-06, 6.339e-06]}
  - {name: torso_link, parent: waist_roll_link, joint: waist_pitch_joint, axis: [0, 1, 0],
     pos: [0, 0, 0], quat: [1, 0, 0, 0],
     mass: 7.818, ipos: [0.00203158, 0.000339683, 0.184568],
     iquat: [0.999803, -6.03319e-05, 0.0198256, 0.00131986],
     diaginertia: [0.121847, 0.109825, 0.0273735]}
  - {name: left_shoulder_pitch_link, parent: torso_link, joint: left_shoulder_pitch_joint,
     axis: [0, 1, 0], pos: [0.0039563, 0.10022, 0.24778],
     quat: [0.990264, 0.139201, 1.38722e-05, -9.86868e-05],
     mass: 0.718, ipos: [0, 0.035892, -0.011628],
     iquat: [0.654152, 0.0130458, -0.326267, 0.68225],
     diaginertia: [0.000465864, 0.000432842, 0.000406394]}
  - {name: left_shoulder_roll_link, parent: left_shoulder_pitch_link,
     joint: left_shoulder_roll_joint, axis: [1, 0, 0], pos: [0, 0.038, -0.013831],
     quat: [0.990268, -0.139172, 0, 0],
     mass: 0.643, ipos: [-0.000227, 0.00727, -0.063243],
     iquat: [0.701256, -0.0196223, -0.00710317, 0.712604],
     diaginertia: [0.000691311, 0.000618011, 0.000388977]}
  - {name: left_shoulder_yaw_link, parent: left_shoulder_roll_link,
     joint: left_shoulder_yaw_joint, axis: [0, 0, 1], pos: [0, 0.00624, -0.1032],
     quat: [1, 0, 0, 0],
     mass: 0.734, ipos: [0.010773, -0.002949, -0.072009],
     iquat: [0.716879, -0.0964829, -0.0679942, 0.687134],
     diaginertia: [0.00106187, 0.00103217, 0.000400661]}
  - {name: left_elbow_link, parent: left_shoulder_yaw_link, joint: left_elbow_joint,
     axis: [0, 1, 0], pos: [0.015783, 0, -0.080518], quat: [1, 0, 0, 0],
     mass: 0.6, ipos: [0.064956, 0.004454, -0.010062],
     iquat: [0.541765, 0.636132, 0.388821, 0.388129],
     diaginertia: [0.000443035, 0.000421612, 0.000259353]}
  - {name: left_wrist_roll_link, parent: left_elbow_link, joint: left_wrist_roll_joint,
     axis: [1, 0, 0], pos: [0.1, 0.00188791, -0.01], quat: [1, 0, 0, 0],
     mass: 0.085445, ipos: [0.0171394, 0.000537591, 4.8864e-07],
     iquat: [0.575338, 0.411667, -0.574906, 0.411094],
     diaginertia: [5.48211e-05, 4.96646e-05, 3.57798e-05]}
  - {name: left_wrist_pitch_link, parent: left_wrist_roll_link, joint: left_wrist_pitch_joint,
     axis: [0, 1, 0], pos: [0.038, 0, 0], quat: [1, 0, 0, 0],
     mass: 0.48405, ipos: [0.0229999, -0.00111685, -0.00111658],
     iquat: [0.249998, 0.661363, 0.293036, 0.643608],
     diaginertia: [0.000430353, 0.000429873, 0.000164648]}
  - {name: left_wrist_yaw_link, parent: left_wrist_pitch_link, joint: left_wrist_yaw_joint,
     axis: [0, 0, 1], pos: [0.046, 0, 0], quat: [1, 0, 0, 0],
     mass: 0.254576, ipos: [0.0708244, 0.000191745, 0.00161742],
     iquat: [0.510571, 0.526295, 0.468078, 0.493188],
     diaginertia: [0.000646113, 0.000559993, 0.000147566]}
  - {name: right_shoulder_pitch_link, parent: torso_link, joint: right_shoulder_pitch_joint,
     axis: [0, 1, 0], pos: [0.0039563, -0.10021, 0.24778],
     quat: [0.990264, -0.139201, 1.38722e-05, 9.86868e-05],
     mass: 0.718, ipos: [0, -0.035892, -0.011628],
     iquat: [0.68225, -0.326267, 0.0130458, 0.654152],
     diaginertia: [0.000465864, 0.000432842, 0.000406394]}
  - {name: right_shoulder_roll_link, parent: right_shoulder_pitch_link,
     joint: right_shoulder_roll_joint, axis: [1, 0, 0], pos: [0, -0.038, -0.013831],
     quat: [0.990268, 0.139172, 0, 0],
     mass: 0.643, ipos: [-0.000227, -0.00727, -0.063243],
     iquat: [0.712604, -0.00710317, -0.0196223, 0.701256],
     diaginertia: [0.000691311, 0.000618011, 0.000388977]}
  - {name: right_shoulder_yaw_link, parent: right_shoulder_roll_link,
     joint: right_shoulder_yaw_joint, axis: [0, 0, 1], pos: [0, -0.00624, -0.1032],
     quat: [1, 0, 0, 0],
     mass: 0.734, ipos: [0.010773, 0.002949, -0.072009],
     iquat: [0.687134, -0.0679942, -0.0964829, 0.716879],
     diaginertia: [0.00106187, 0.00103217, 0.000400661]}
  - {name: right_elbow_link, parent: right_shoulder_yaw_link, joint: right_elbow_joint,
     axis: [0, 1, 0], pos: [0.015783, 0, -0.080518], quat: [1, 0, 0, 0],
     mass: 0.6, ipos: [0.064956, -0.004454, -0.010062],
     iquat: [0.388129, 0.388821, 0.636132, 0.541765],
     diaginertia: [0.000443035, 0.000421612, 0.000259353]}
  - {name: right_wrist_roll_link, parent: right_elbow_link, joint: right_wrist_roll_joint,
     axis: [1, 0, 0], pos: [0.1, -0.00188791, -0.01], quat: [1, 0, 0, 0],
     mass: 0.085445, ipos: [0.0171394, -0.000537591, 4.8864e-07],
     iquat: [0.411667, 0.575338, -0.411094, 0.574906],
     diaginertia: [5.48211e-05, 4.96646e-05, 3.57798e-05]}
  - {name: right_wrist_pitch_link, parent: right_wrist_roll_link, joint: right_wrist_pitch_joint,
     axis: [0, 1, 0], pos: [0.038, 0, 0], quat: [1, 0, 0, 0],
     mass: 0.48405, ipos: [0.0229999, 0.00111685, -0.00111658],
     iquat: [0.643608, 0.293036, 0.661363, 0.249998],
     diaginertia: [0.000430353, 0.000429873, 0.000164648]}
  - {name: right_wrist_yaw_link, parent: right_wrist_pitch_link, joint: right_wrist_yaw_joint,
     axis: [0, 0, 1], pos: [0.046, 0, 0], quat: [1, 0, 0, 0],
     mass: 0.254576, ipos: [0.0708244, -0.000191745, 0.00161742],
     iquat: [0.493188, 0.468078, 0.526295, 0.510571],
     diaginertia: [0.000646113, 0.000559993, 0.000147566]}

# Sole contact points (fact sheet §1.5): four spheres per foot in *_ankle_roll_link.
# Unitree's files use radius 0.005 with the centres 0.03 below the ankle-roll origin, so the
# sole is 0.035 below it; we keep that sole plane and the four contact points.
sole_spheres:
  radius_m: 0.005
  points_m: [[-0.05, 0.025, -0.03], [-0.05, -0.025, -0.03], [0.12, 0.03, -0.03],
             [0.12, -0.03, -0.03]]

# IMU sites (fact sheet §1.5, rev_1_0 MJCF/URDF); frames aligned with their bodies.
sites:
  - {name: imu_in_pelvis, body: pelvis, pos: [0.04525, 0, -0.08339]}
  - {name: imu_in_torso, body: torso_link, pos: [-0.03959, -0.00224, 0.14792]}

# Body envelope, designed here: capsules (fromto in the body frame + radius), spheres (centre +
# radius) and boxes (centre + half sizes). Clear of the floor and of each other in the zero and
# default poses, so that standing touches the floor with the sole spheres only.
collision:
  - {body: pelvis, group: trunk, fromto: [0, -0.07, -0.07, 0, 0.07, -0.07], radius: 0.07}
  - {body: torso_link, group: trunk, fromto: [0, 0, 0.06, 0, 0, 0.3], radius: 0.085}
  - {body: torso_link, group: trunk, sphere: [0.01, 0, 0.43], radius: 0.075}
  - {body: left_hip_roll_link, group: left_leg, fromto: [0.01, 0, -0.02, 0.025, 0, -0.1],
     radius: 0.045}
  - {body: left_hip_yaw_link, group: left_leg, fromto: [-0.01, 0, -0.05, -0.07, 0, -0.16],
     radius: 0.05}
  - {body: left_knee_link, group: left_leg, fromto: [0, 0, -0.03, 0, 0, -0.26], radius: 0.04}
  - {body: left_ankle_roll_link, group: left_leg, box: [0.035, 0, -0.02],
     half: [0.085, 0.03, 0.011]}
  - {body: right_hip_roll_link, group: right_leg, fromto: [0.01, 0, -0.02, 0.025, 0, -0.1],
     radius: 0.045}
  - {body: right_hip_yaw_link, group: right_leg, fromto: [-0.01, 0, -0.05, -0.07, 0, -0.16],
     radius: 0.05}
  - {body: right_knee_link, group: right_leg, fromto: [0, 0, -0.03, 0, 0, -0.26], radius: 0.04}
  - {body: right_ankle_roll_link, group: right_leg, box: [0.035, 0, -0.02],
     half: [0.085, 0.03, 0.011]}
  - {body: left_shoulder_roll_link, group: left_arm, fromto: [0, 0, -0.04, 0, 0.005, -0.1],
     radius: 0.035}
  - {body: left_shoulder_yaw_link, group: left_arm, fromto: [0, 0, -0.01, 0.012, 0, -0.075],
     radius: 0.035}
  - {body: left_elbow_link, group: left_arm, fromto: [0.02, 0, -0.005, 0.1, 0.0019, -0.01],
     radius: 0.03}
  - {body: left_wrist_pitch_link, group: left_arm, fromto: [0, 0, 0, 0.046, 0, 0], radius: 0.028}
  - {body: left_wrist_yaw_link, group: left_arm, fromto: [0.02, 0, 0, 0.1, 0, 0], radius: 0.032}
  - {body: right_shoulder_roll_link, group: right_arm, fromto: [0, 0, -0.04, 0, -0.005, -0.1],
     radius: 0.035}
  - {body: right_shoulder_yaw_link, group: right_arm, fromto: [0, 0, -0.01, 0.012, 0, -0.075],
     radius: 0.035}
  - {body: right_elbow_link, group: right_arm, fromto: [0.02, 0, -0.005, 0.1, -0.0019, -0.01],
     radius: 0.03}
  - {body: right_wrist_pitch_link, group: right_arm, fromto: [0, 0, 0, 0.046, 0, 0],
     radius: 0.028}
  - {body: right_wrist_yaw_link, group: right_arm, fromto: [0.02, 0, 0, 0.1, 0, 0],
     radius: 0.032}
