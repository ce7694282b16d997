# CAN motor map for the `can` HAL backend: the 29 G1 joints as MIT-mode actuators.
#
# READ FIRST: the Unitree G1's own motor bus is internal and not exposed; a G1 is commanded
# over DDS (the `unitree` backend). This map is for MIT-protocol actuators on a CAN bus of your
# own — a bench, a test rig, or a robot built with Mini-Cheetah-style drivers (bgkatz firmware,
# CubeMars AK, Damiao DM in MIT mode) — laid out joint-for-joint like the G1 so the same
# runtime, bundles and safety paths drive it. Loaded by rbfm_sdk.hal.can_config.load_can_map,
# which checks it against the robot config (firmware_configs/g1_29dof.yaml).
#
# Protocol (MIT / Mini-Cheetah, bgkatz/motorcontrol can.c): standard 11-bit IDs, DLC 8.
#   command host -> motor on the motor's id: p 16 bit, v 12, kp 12, kd 12, t_ff 12;
#   reply motor -> host on `master_id`, CubeMars 8-byte variant: byte 0 motor id, p 16, v 12,
#   t 12, byte 6 temperature (°C + 40), byte 7 error code.
#   Special frames FF..FF FC enable, FD disable, FE set zero.
# Every field is quantised linearly over the model's range; host and motor must use the SAME
# ranges (on bgkatz/Damiao firmware they are flash parameters / registers: set them to these).
#
# Bus budget (python-can/DEPENDENCIES figure: ~130 bits per 8-byte frame): one exchange is a
# command and a reply per motor; the backend does up to 2 exchanges per 50 Hz tick (a poll at
# read_state, the command at write_command): 29 motors on one 1 Mbit/s bus would be ~75 % load,
# so the joints are split over four buses by limb (at most 10 motors, ~26 % each at 50 Hz).
# The backend refuses to connect above CanOptions.max_bus_load.
#
# SocketCAN set-up per bus (bitrate is set here, not by the SDK; the default txqueuelen of 10
# drops frames when a bus's 10 commands go out back to back):
#   ip link set can0 type can bitrate 1000000 restart-ms 100 && ip link set can0 txqueuelen 1000
#   ip link set can0 up
schema_version: 1
robot_id: unitree_g1_29dof_rev_1_0

# channel: the logical name; CanOptions.channels maps these (in this order) to real interfaces.
buses:
  - {channel: can0, bitrate_bit_s: 1000000, master_id: 0}   # left leg
  - {channel: can1, bitrate_bit_s: 1000000, master_id: 0}   # right leg
  - {channel: can2, bitrate_bit_s: 1000000, master_id: 0}   # waist + left arm
  - {channel: can3, bitrate_bit_s: 1000000, master_id: 0}   # right arm

# MIT quantisation ranges [min, max] per motor model. The G1 actuator names below are
# stand-ins: MIT drivers configured to cover that G1 joint class. Choices:
# - position ±12.5 rad: the bgkatz/CubeMars/Damiao default; covers every joint range (|q| ≤ 3.09)
#   at 25/65535 = 0.38 mrad per step.
# - velocity: the smallest round range above the class's dq_max (finer steps than ±65).
# - kp 0..500: the common default; covers the stiff standby gains (≤ 350) and tracker gains.
# - kd: the bgkatz default 0..5 is NOT enough — the damping mode every fault path ends in uses
#   kd 8 on every joint and the knees' standby gain is kd 10 — so 0..10 (0..12.5 on the 7520-22
#   knee/hip-roll class for headroom above 10): 2.4–3.1 mN·m·s/rad per step.
# - torque: a round range just above the class's tau_max (measured torque is limited there).
motor_models:
  "7520-14": {position_rad: [-12.5, 12.5], velocity_rad_s: [-40, 40], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 10], torque_nm: [-100, 100]}
  "7520-22": {position_rad: [-12.5, 12.5], velocity_rad_s: [-25, 25], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 12.5], torque_nm: [-150, 150]}
  "5020x2": {position_rad: [-12.5, 12.5], velocity_rad_s: [-40, 40], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 10], torque_nm: [-60, 60]}
  "5020": {position_rad: [-12.5, 12.5], velocity_rad_s: [-40, 40], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 10], torque_nm: [-30, 30]}
  "4010": {position_rad: [-12.5, 12.5], velocity_rad_s: [-25, 25], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 10], torque_nm: [-6, 6]}
  # Catalogue defaults (fact sheet §4.1) for swapping in real parts; note their kd 0..5 cannot
  # carry the damping mode's kd 8, so the loader refuses them until KD_MAX is raised.
  "AK80-9": {position_rad: [-12.5, 12.5], velocity_rad_s: [-50, 50], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 5], torque_nm: [-18, 18]}
  "AK60-6": {position_rad: [-12.5, 12.5], velocity_rad_s: [-45, 45], kp_nm_per_rad: [0, 500], kd_nm_s_per_rad: [0, 5], torque_nm: [-15, 15]}

# One entry per joint of the robot config (every joint exactly once); ids unique per bus.
motors:
  - {joint: left_hip_pitch_joint, channel: can0, id: 1, model: "7520-14"}
  - {joint: left_hip_roll_joint, channel: can0, id: 2, model: "7520-22"}
  - {joint: left_hip_yaw_joint, channel: can0, id: 3, model: "7520-14"}
  - {joint: left_knee_joint, channel: can0, id: 4, model: "7520-22"}
  - {joint: left_ankle_pitch_joint, channel: can0, id: 5, model: "5020x2"}
  - {joint: left_ankle_roll_joint, channel: can0, id: 6, model: "5020x2"}
  - {joint: right_hip_pitch_joint, channel: can1, id: 1, model: "7520-14"}
  - {joint: right_hip_roll_joint, channel: can1, id: 2, model: "7520-22"}
  - {joint: right_hip_yaw_joint, channel: can1, id: 3, model: "7520-14"}
  - {joint: right_knee_joint, channel: can1, id: 4, model: "7520-22"}
  - {joint: right_ankle_pitch_joint, channel: can1, id: 5, model: "5020x2"}
  - {joint: right_ankle_roll_joint, channel: can1, id: 6, model: "5020x2"}
  - {joint: waist_yaw_joint, channel: can2, id: 1, model: "7520-14"}
  - {joint: waist_roll_joint, channel: can2, id: 2, model: "5020x2"}
  - {joint: waist_pitch_joint, channel: can2, id: 3, model: "5020x2"}
  - {joint: left_shoulder_pitch_joint, channel: can2, id: 4, model: "5020"}
  - {joint: left_shoulder_roll_joint, channel: can2, id: 5, model: "5020"}
  - {joint: left_shoulder_yaw_joint, channel: can2, id: 6, model: "5020"}
  - {joint: left_elbow_joint, channel: can2, id: 7, model: "5020"}
  - {joint: left_wrist_roll_joint, channel: can2, id: 8, model: "5020"}
  - {joint: left_wrist_pitch_joint, channel: can2, id: 9, model: "4010"}
  - {joint: left_wrist_yaw_joint, channel: can2, id: 10, model: "4010"}
  - {joint: right_shoulder_pitch_joint, channel: can3, id: 1, model: "5020"}
  - {joint: right_shoulder_roll_joint, channel: can3, id: 2, model: "5020"}
  - {joint: right_shoulder_yaw_joint, channel: can3, id: 3, model: "5020"}
  - {joint: right_elbow_joint, channel: can3, id: 4, model: "5020"}
  - {joint: right_wrist_roll_joint, channel: can3, id: 5, model: "5020"}
  - {joint: right_wrist_pitch_joint, channel: can3, id: 6, model: "4010"}
  - {joint: right_wrist_yaw_joint, channel: can3, id: 7, model: "4010"}
