# Global localisation of the Unitree G1 29-DoF (paper appendix "Global Localization"):
# one tracker rigidly mounted on the rear of the pelvis, one strapped to the operator's hand,
# both streamed over TCP at 100 Hz (protocol rbfm-pose/1, rbfm_sdk/localization/protocol.py).
#
# Frames: the stream is in the tracker world (z up, metres, quaternions w x y z); the SDK
# re-anchors it at the robot's initial footprint (rbfm_sdk/localization/world.py).
# Loaded and validated by rbfm_sdk.localization.config.load_localization_config();
# unknown keys are errors. Units are SI.
schema_version: 1
robot_id: unitree_g1_29dof_rev_1_0
stream:
  host: 127.0.0.1          # anything but loopback requires the shared token
  port: 7301
  token_env: RBFM_POSE_TOKEN   # the token is read from this environment variable, never stored here
  rate_hz: 100.0
  clock_sync: source       # source: stamps are in our clock (emulator, same host);
                           # offset: estimate the sender clock offset from arrival times
  connect_timeout_s: 1.0
  backoff_min_s: 0.05
  backoff_max_s: 2.0
calibration:               # anchoring the world at the initial footprint (robot standing still)
  samples: 20              # 0.2 s of pelvis samples averaged
  max_motion_m: 0.02
  floor_z_m: 0.0           # floor height in the tracker world (its own calibration puts it at 0)
filter:                    # defaults of every tracker's Kalman filter; a tracker may override keys
  pos_noise_m: 0.003       # per axis; VIVE Ultimate precision ≈ 5 mm (Kulozik & Jarrassé 2024)
  rot_noise_rad: 0.005     # per axis (≈0.3°)
  accel_psd_m2_s3: 1.0
  ang_accel_psd_rad2_s3: 0.5
  init_vel_std_m_s: 1.0
  init_ang_vel_std_rad_s: 2.0
  gate_chi2: 22.458        # χ²(6) at 0.999
  reset_after_rejections: 5
  stale_after_s: 0.1       # 10 missed samples
  max_extrapolation_s: 0.1 # hold the pose after this; reaching pauses on stale
  recovery_blend_s: 0.3    # when samples return, ease from the held pose (never a step)
trackers:
  - name: pelvis
    role: root
    # Pose of the tracker in the pelvis frame (T_pelvis_tracker): on the rear of the pelvis,
    # 0.1 m behind its origin, axes aligned. Measure it on your robot's mount.
    mount_pos_m: [-0.1, 0.0, 0.0]
    mount_quat_wxyz: [1.0, 0.0, 0.0, 0.0]
    filter: {accel_psd_m2_s3: 0.5}   # a walking pelvis is smooth (step bob ≈ 1 m/s²)
  - name: hand
    role: target
    mount_pos_m: [0.0, 0.0, 0.0]   # the tracked point is the tracker itself
    mount_quat_wxyz: [1.0, 0.0, 0.0, 0.0]
    filter: {accel_psd_m2_s3: 1.0}   # a hand is not; lower values gate real motion (bench)
emulator:                  # impairments of the emulated trackers (rbfm_sdk/localization/emulator.py)
  pos_noise_m: 0.003
  rot_noise_rad: 0.005
  latency_s: 0.010
  jitter_s: 0.002
  dropout_rate_hz: 0.0
  dropout_mean_s: 0.05
  outlier_prob: 0.002
  outlier_m: 0.3
