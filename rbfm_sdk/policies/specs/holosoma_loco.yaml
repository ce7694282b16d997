# holosoma's RL-trained G1 29-DoF velocity-command walking policy (PPO), as data.
#
# Model: the registry package holosoma-inference==0.1.3 (Amazon FAR). Licence: Apache-2.0 in
# its source repository amazon-far/holosoma; the wheel itself carries no licence metadata.
# Installed without its dependencies (requirements-experts.txt pins version and wheel hash);
# onnxruntime runs the model.
#
# Conventions read from the package's own sources (policies/base.py, policies/locomotion.py,
# config/config_values/{observation,robot,task}.py) and the model's ONNX metadata.
name: holosoma-loco
description: holosoma G1 29-DoF locomotion (PPO), velocity command [vx, vy, wz] at 50 Hz
source:
  package: holosoma_inference
  distribution: holosoma-inference==0.1.3
  resource: models/loco/g1_29dof/ppo_g1_29dof.onnx
  sha256: c9d310f479c2da1e86f468de24f64e102a2a275c14eed0fa341473612d942294
  license: Apache-2.0 (source repository amazon-far/holosoma; the wheel has no licence metadata)
model:
  input: actor_obs
  output: action
  metadata_encoding: json
rate_hz: 50
joints:
  names_metadata: dof_names      # policy order; mapped to the SDK order by name
  kp_metadata: kp                # N·m/rad, policy order
  kd_metadata: kd                # N·m·s/rad, policy order
  # holosoma's robot config default_dof_angles (not in the ONNX); every policy joint
  default_q_rad:
    left_hip_pitch_joint: -0.312
    left_hip_roll_joint: 0
    left_hip_yaw_joint: 0
    left_knee_joint: 0.669
    left_ankle_pitch_joint: -0.363
    left_ankle_roll_joint: 0
    right_hip_pitch_joint: -0.312
    right_hip_roll_joint: 0
    right_hip_yaw_joint: 0
    right_knee_joint: 0.669
    right_ankle_pitch_joint: -0.363
    right_ankle_roll_joint: 0
    waist_yaw_joint: 0
    waist_roll_joint: 0
    waist_pitch_joint: 0
    left_shoulder_pitch_joint: 0.2
    left_shoulder_roll_joint: 0.2
    left_shoulder_yaw_joint: 0
    left_elbow_joint: 0.6
    left_wrist_roll_joint: 0
    left_wrist_pitch_joint: 0
    left_wrist_yaw_joint: 0
    right_shoulder_pitch_joint: 0.2
    right_shoulder_roll_joint: -0.2
    right_shoulder_yaw_joint: 0
    right_elbow_joint: 0.6
    right_wrist_roll_joint: 0
    right_wrist_pitch_joint: 0
    right_wrist_yaw_joint: 0
observation:
  order: alphabetical            # holosoma sorts the terms by name, whatever the list order
  history_length: 1
  terms:
    - {name: base_ang_vel, scale: 0.25}
    - {name: projected_gravity}
    - {name: command_lin_vel}
    - {name: command_ang_vel}
    - {name: dof_pos}
    - {name: dof_vel, scale: 0.05}
    - {name: actions}
    - {name: sin_phase}
    - {name: cos_phase}
phase:
  period_s: 1.0
  offsets_rad: [0.0, 3.141592653589793]
  stand_threshold: 0.01          # |v| and |wz| below this: both feet held at stand_phase_rad
  stand_phase_rad: 3.141592653589793
action:
  scale: 0.25                    # q* = default + scale · clip(raw, ±clip)
  clip: 100.0
  feedback: clipped              # the 'actions' term sees clip(raw), unscaled
command:
  vx_m_s: [-1.0, 1.0]
  vy_m_s: [-1.0, 1.0]
  wz_rad_s: [-1.0, 1.0]
  # What the policy is sent per unit of the twist it should achieve. Achieved / sent on this
  # emulator, steady state, 12 s lockstep runs (`rbfm-sdk run --hal mujoco --lockstep --policy
  # holosoma-loco --cmd-vel VX,VY,WZ`, which sends VX,VY,WZ times these): forward 0.87 / 0.77 /
  # 0.71 / 0.64 at 0.2-0.5 m/s, sideways 0.69 / 0.60 / 0.53 at 0.1-0.2 m/s, turning 0.86-0.91
  # at 0.2-0.5 rad/s, walking or in place (0.73-0.83 at 0.15 rad/s and less, in place).
  # Following a reference it is sent the reference twist times these (a planner trained on
  # its walks plans what it achieved; sent unscaled, each replan saw a slower prefix and
  # sideways walks faded out). The turn was sent 1.3, which turned the robot 1.14x the
  # reference: a closed loop whose planner continues the turn it measured then turns ever
  # faster (the gait blend sends less still: its turn_follow).
  follow_gain: [1.3, 1.6, 1.15]
