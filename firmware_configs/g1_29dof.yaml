# Unitree G1 29-DoF, hardware rev_1_0 (LowState.mode_machine == 5), as data.
#
# One source of truth: the MJCF builder, the HAL and the runtime all read this file.
# Units are SI (rad, rad/s, N·m, kg·m², N·m·s/rad). Joints are listed in Unitree SDK motor
# order (LowCmd.motor_cmd[i]); the order of this list *is* the index.
#
# Sources (public repositories, as compiled in the project's fact sheet):
# - ranges, effort, velocity: unitree_rl_gym g1_description/g1_29dof_rev_1_0.{xml,urdf}
#   (hip roll is the 7520-22 actuator at 139 N·m on rev_1_0, not 88 as on the older g1_29dof);
# - armature: rotor inertia × gear², as BeyondMimic robots/g1.py and TWIST derive it
#   (ankles and waist roll/pitch are parallel-linkage pairs: 2 × the 5020 value);
# - damping 0.05 and frictionloss 0.2 (0.1 on the 4010 wrist pitch/yaw motors):
#   unitree_mujoco g1_29dof.xml, the simulator Unitree tunes against its real motors;
# - default pose: unitree_rl_lab FixStand / UNITREE_G1_29DOF_CFG (legs -0.1,0,0,0.3,-0.2,0,
#   arms bent away from the body so the hands clear the thighs);
# - kp/kd: the *stiff standby* set (BeyondMimic standby controller, holosoma) used by the
#   stand / RAMP / HOLD phases. Why this set: under pure joint PD with no policy, the softer
#   policy gains (unitree_rl_lab kp 100/150/40) let the robot fall within seconds, while these
#   hold the default pose; a tracker brings its own gains in its bundle manifest.
#   Damping mode (every fault path ends here): kp 0, kd 8 as in SONIC and unitree_rl_gym.
schema_version: 1
robot_id: unitree_g1_29dof_rev_1_0
mode_machine: 5
control_dt_s: 0.02
# Free-joint pose the emulator starts from: feet flat on the floor in the default pose
# (pelvis 0.7842 m for legs -0.1, 0.3, -0.2 from an independent FK, fact sheet §1.5).
initial_root_pos_m: [0.0, 0.0, 0.7842]
initial_root_quat_wxyz: [1.0, 0.0, 0.0, 0.0]
joints:
  - {name: left_hip_pitch_joint, motor: "7520-14", q_min_rad: -2.5307, q_max_rad: 2.8798, dq_max_rad_s: 32, tau_max_nm: 88, armature_kg_m2: 0.010178, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: -0.1, kp_nm_per_rad: 350, kd_nm_s_per_rad: 5}
  - {name: left_hip_roll_joint, motor: "7520-22", q_min_rad: -0.5236, q_max_rad: 2.9671, dq_max_rad_s: 20, tau_max_nm: 139, armature_kg_m2: 0.025102, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: left_hip_yaw_joint, motor: "7520-14", q_min_rad: -2.7576, q_max_rad: 2.7576, dq_max_rad_s: 32, tau_max_nm: 88, armature_kg_m2: 0.010178, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: left_knee_joint, motor: "7520-22", q_min_rad: -0.087267, q_max_rad: 2.8798, dq_max_rad_s: 20, tau_max_nm: 139, armature_kg_m2: 0.025102, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.3, kp_nm_per_rad: 300, kd_nm_s_per_rad: 10}
  - {name: left_ankle_pitch_joint, motor: "5020x2", q_min_rad: -0.87267, q_max_rad: 0.5236, dq_max_rad_s: 37, tau_max_nm: 50, armature_kg_m2: 0.007219, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: -0.2, kp_nm_per_rad: 300, kd_nm_s_per_rad: 5}
  - {name: left_ankle_roll_joint, motor: "5020x2", q_min_rad: -0.2618, q_max_rad: 0.2618, dq_max_rad_s: 37, tau_max_nm: 50, armature_kg_m2: 0.007219, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 150, kd_nm_s_per_rad: 5}
  - {name: right_hip_pitch_joint, motor: "7520-14", q_min_rad: -2.5307, q_max_rad: 2.8798, dq_max_rad_s: 32, tau_max_nm: 88, armature_kg_m2: 0.010178, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: -0.1, kp_nm_per_rad: 350, kd_nm_s_per_rad: 5}
  - {name: right_hip_roll_joint, motor: "7520-22", q_min_rad: -2.9671, q_max_rad: 0.5236, dq_max_rad_s: 20, tau_max_nm: 139, armature_kg_m2: 0.025102, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: right_hip_yaw_joint, motor: "7520-14", q_min_rad: -2.7576, q_max_rad: 2.7576, dq_max_rad_s: 32, tau_max_nm: 88, armature_kg_m2: 0.010178, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: right_knee_joint, motor: "7520-22", q_min_rad: -0.087267, q_max_rad: 2.8798, dq_max_rad_s: 20, tau_max_nm: 139, armature_kg_m2: 0.025102, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.3, kp_nm_per_rad: 300, kd_nm_s_per_rad: 10}
  - {name: right_ankle_pitch_joint, motor: "5020x2", q_min_rad: -0.87267, q_max_rad: 0.5236, dq_max_rad_s: 37, tau_max_nm: 50, armature_kg_m2: 0.007219, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: -0.2, kp_nm_per_rad: 300, kd_nm_s_per_rad: 5}
  - {name: right_ankle_roll_joint, motor: "5020x2", q_min_rad: -0.2618, q_max_rad: 0.2618, dq_max_rad_s: 37, tau_max_nm: 50, armature_kg_m2: 0.007219, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 150, kd_nm_s_per_rad: 5}
  - {name: waist_yaw_joint, motor: "7520-14", q_min_rad: -2.618, q_max_rad: 2.618, dq_max_rad_s: 32, tau_max_nm: 88, armature_kg_m2: 0.010178, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: waist_roll_joint, motor: "5020x2", q_min_rad: -0.52, q_max_rad: 0.52, dq_max_rad_s: 37, tau_max_nm: 50, armature_kg_m2: 0.007219, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: waist_pitch_joint, motor: "5020x2", q_min_rad: -0.52, q_max_rad: 0.52, dq_max_rad_s: 37, tau_max_nm: 50, armature_kg_m2: 0.007219, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 200, kd_nm_s_per_rad: 5}
  - {name: left_shoulder_pitch_joint, motor: "5020", q_min_rad: -3.0892, q_max_rad: 2.6704, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.3, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: left_shoulder_roll_joint, motor: "5020", q_min_rad: -1.5882, q_max_rad: 2.2515, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.25, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: left_shoulder_yaw_joint, motor: "5020", q_min_rad: -2.618, q_max_rad: 2.618, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: left_elbow_joint, motor: "5020", q_min_rad: -1.0472, q_max_rad: 2.0944, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.97, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: left_wrist_roll_joint, motor: "5020", q_min_rad: -1.97222, q_max_rad: 1.97222, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.15, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: left_wrist_pitch_joint, motor: "4010", q_min_rad: -1.61443, q_max_rad: 1.61443, dq_max_rad_s: 22, tau_max_nm: 5, armature_kg_m2: 0.00425, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.1, default_q_rad: 0.0, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: left_wrist_yaw_joint, motor: "4010", q_min_rad: -1.61443, q_max_rad: 1.61443, dq_max_rad_s: 22, tau_max_nm: 5, armature_kg_m2: 0.00425, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.1, default_q_rad: 0.0, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_shoulder_pitch_joint, motor: "5020", q_min_rad: -3.0892, q_max_rad: 2.6704, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.3, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_shoulder_roll_joint, motor: "5020", q_min_rad: -2.2515, q_max_rad: 1.5882, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: -0.25, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_shoulder_yaw_joint, motor: "5020", q_min_rad: -2.618, q_max_rad: 2.618, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.0, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_elbow_joint, motor: "5020", q_min_rad: -1.0472, q_max_rad: 2.0944, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: 0.97, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_wrist_roll_joint, motor: "5020", q_min_rad: -1.97222, q_max_rad: 1.97222, dq_max_rad_s: 37, tau_max_nm: 25, armature_kg_m2: 0.00361, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.2, default_q_rad: -0.15, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_wrist_pitch_joint, motor: "4010", q_min_rad: -1.61443, q_max_rad: 1.61443, dq_max_rad_s: 22, tau_max_nm: 5, armature_kg_m2: 0.00425, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.1, default_q_rad: 0.0, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}
  - {name: right_wrist_yaw_joint, motor: "4010", q_min_rad: -1.61443, q_max_rad: 1.61443, dq_max_rad_s: 22, tau_max_nm: 5, armature_kg_m2: 0.00425, damping_nm_s_per_rad: 0.05, frictionloss_nm: 0.1, default_q_rad: 0.0, kp_nm_per_rad: 40, kd_nm_s_per_rad: 3}

damping_mode:
  kd_nm_s_per_rad: 8.0
safety:
  fall_height_m: 0.3          # pelvis at or below: fallen (paper appendix, failure definition)
  tilt_max_rad: 1.0           # angle between pelvis z and world z (unitree_rl_lab watchdog)
  stale_state_s: 0.1          # HAL state older than this: fault (5 control ticks)
  joint_velocity_factor: 1.0  # |dq| above factor × dq_max_rad_s: fault
  motor_temp_enter_c: 90.0    # over-temperature fault enters (SONIC)
  motor_temp_exit_c: 85.0     # ... and clears below this
