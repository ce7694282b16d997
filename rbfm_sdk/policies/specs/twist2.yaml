# TWIST2's general motion tracker (amazon-far/TWIST2, commit d5c7108e9ef8, MIT licence), a
# reference-driven G1 29-DoF policy, as data. The SDK does not ship its weights: point the
# spec at your copy (`rbfm-sdk run --tracker twist2 --tracker-model PATH`, or set
# RBFM_TWIST2_MODEL=PATH); its sha256 is checked at every load.
#
# Conventions read from TWIST2's own code at that commit (file:line), not guessed:
#   S = deploy_real/server_low_level_g1_sim.py (its sim2sim deploy loop)
#   M = deploy_real/server_motion_lib.py (build_mimic_obs: the command from the reference)
#   L = pose/pose/utils/motion_lib_pkl.py (reference velocities and interpolation)
#   R = deploy_real/data_utils/rot_utils.py (Euler angles)
name: twist2
description: TWIST2 G1 29-DoF general motion tracker (reference-driven), 50 Hz
source:
  env: RBFM_TWIST2_MODEL
  get: "https://github.com/amazon-far/TWIST2 (commit d5c7108e9ef8), file assets/ckpts/twist2_1017_20k.onnx (3,184,908 bytes, MIT licence)"
  sha256: 2d1fb3a31e4e967f70ecfefc3ad1e7b2ac491677068b89f60b565a94e7735061
  license: MIT (amazon-far/TWIST2 LICENSE, Copyright 2025 Yanjie Ze)
model:
  input: input                   # [B, 1432] float32; its observation normaliser is in the graph
  output: output                 # [B, 29] raw actions
  metadata_encoding: none
# 50 Hz: S:98 sets decimation = 1 / (policy_frequency · 1 ms); its training config
# (legged_gym/.../g1_mimic_distill_config.py:136,140) is 10 × 2 ms. S:416 defaults to 100 Hz,
# at which 2 of 3 walks fell here.
rate_hz: 50
joints:
  # MJCF order = SDK order (S:104-110 lists legs, waist, arms in that order)
  names: [left_hip_pitch_joint, left_hip_roll_joint, left_hip_yaw_joint, left_knee_joint,
          left_ankle_pitch_joint, left_ankle_roll_joint, right_hip_pitch_joint,
          right_hip_roll_joint, right_hip_yaw_joint, right_knee_joint, right_ankle_pitch_joint,
          right_ankle_roll_joint, waist_yaw_joint, waist_roll_joint, waist_pitch_joint,
          left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint,
          left_elbow_joint, left_wrist_roll_joint, left_wrist_pitch_joint,
          left_wrist_yaw_joint, right_shoulder_pitch_joint, right_shoulder_roll_joint,
          right_shoulder_yaw_joint, right_elbow_joint, right_wrist_roll_joint,
          right_wrist_pitch_joint, right_wrist_yaw_joint]
  # S:123-129 stiffness (N·m/rad) and S:130-136 damping (N·m·s/rad); S:139-145 also clips
  # its torques at the kp values, the emulator at the motors' limits (no difference measured)
  kp: [100, 100, 100, 150, 40, 40,  100, 100, 100, 150, 40, 40,  150, 150, 150,
       40, 40, 40, 40, 4.0, 4.0, 4.0,  40, 40, 40, 40, 4.0, 4.0, 4.0]
  kd: [2, 2, 2, 4, 2, 2,  2, 2, 2, 4, 2, 2,  4, 4, 4,
       5, 5, 5, 5, 0.2, 0.2, 0.2,  5, 5, 5, 5, 0.2, 0.2, 0.2]
  # S:104-110 default_dof_pos: the pose actions and the dof_pos term are relative to
  # (its initial MuJoCo pose, S:112-121, holds the shoulders at ±0.2: not the policy's)
  default_q_rad:
    left_hip_pitch_joint: -0.2
    left_hip_roll_joint: 0
    left_hip_yaw_joint: 0
    left_knee_joint: 0.4
    left_ankle_pitch_joint: -0.2
    left_ankle_roll_joint: 0
    right_hip_pitch_joint: -0.2
    right_hip_roll_joint: 0
    right_hip_yaw_joint: 0
    right_knee_joint: 0.4
    right_ankle_pitch_joint: -0.2
    right_ankle_roll_joint: 0
    waist_yaw_joint: 0
    waist_roll_joint: 0
    waist_pitch_joint: 0
    left_shoulder_pitch_joint: 0
    left_shoulder_roll_joint: 0.4
    left_shoulder_yaw_joint: 0
    left_elbow_joint: 1.2
    left_wrist_roll_joint: 0
    left_wrist_pitch_joint: 0
    left_wrist_yaw_joint: 0
    right_shoulder_pitch_joint: 0
    right_shoulder_roll_joint: -0.4
    right_shoulder_yaw_joint: 0
    right_elbow_joint: 1.2
    right_wrist_roll_joint: 0
    right_wrist_pitch_joint: 0
    right_wrist_yaw_joint: 0
# The command is read from the reference frame 0.02 s ahead: M:33-35 takes the motion at
# t + tar_motion_steps · 0.02 s with --steps "1" (M:286-289). Velocities by central
# differences (L:196 root velocity, L:212 joint velocity, L:233-263 angular velocity from
# q(k+1) q(k-1)^-1), rotated into the reference root frame (M:50-51).
reference:
  ahead_ticks: 1
observation:
  order: listed
  history_length: 1
  # One frame = the 35-d mimic command (M:83-91) + 92 of proprioception (S:248-254) = 127.
  # Observation = [frame now, the 10 previous frames oldest first, the command again]
  # (S:171-174 zero-filled history, S:281-287: the history is read before this frame is
  # appended) = 127 · 11 + 35 = 1432 (S:162's comment says 1402: an arithmetic slip).
  frame_history: 10
  terms:
    - {name: ref_root_lin_vel_xy}            # M:85 root velocity x, y in the root frame
    - {name: ref_root_height}                # M:86 root z
    - {name: ref_roll_pitch}                 # M:88 roll, pitch (M:44, R:74-98 Euler Z-Y-X)
    - {name: ref_yaw_rate}                   # M:89 root angular velocity z, root frame
    - {name: ref_dof_pos}                    # M:90 joint positions, absolute
    - {name: base_ang_vel, scale: 0.25}      # S:249 qvel[3:6] (pelvis, body frame) × 0.25
    - {name: base_roll_pitch}                # S:245, S:250 quatToEuler(pelvis quat)[:2]
    - {name: dof_pos}                        # S:251 q − default_dof_pos
    - {name: dof_vel, scale: 0.05,           # S:246-247, S:252 ankles (S:155) zeroed, × 0.05
       zero_joints: [left_ankle_pitch_joint, left_ankle_roll_joint,
                     right_ankle_pitch_joint, right_ankle_roll_joint]}
    - {name: actions}                        # S:253 last_action (S:337: the raw output)
  tail:                                      # S:285 future_obs = the same command again
    - {name: ref_root_lin_vel_xy}
    - {name: ref_root_height}
    - {name: ref_roll_pitch}
    - {name: ref_yaw_rate}
    - {name: ref_dof_pos}
action:
  scale: 0.5                     # S:147-153, S:339
  clip: 10.0                     # S:338 (its training config clips at 5: g1_mimic_distill_config.py:144)
  feedback: raw                  # S:337 last_action = the output before the clip
