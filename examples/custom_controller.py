"""Drive the G1 through the HAL with your own controller: a 0.5 Hz wave of both arms.

    python examples/custom_controller.py                 # the MuJoCo emulator, lockstep
    python examples/custom_controller.py --hal mock      # the scripted mock (ideal servo)
    python examples/custom_controller.py --realtime      # emulator paced to the wall clock

The same loop runs on every backend: read the state, compute a command, write it, move to the
next 50 Hz tick (``advance`` in lockstep, an absolute wall-clock deadline otherwise). Every
command is validated against the firmware config before anything is sent, and leaving the
``with`` block (normally, on an exception or on Ctrl-C) puts the motors in damping.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.hal import JointCommand, RobotBackend, RobotState, create_backend

ARM_WAVE_RAD = 0.4  # amplitude on shoulder pitch, half of it on the elbow
WAVE_HZ = 0.5


class ArmWave:
    """Your controller: hold the legs and waist at the default pose, wave the arms."""

    def __init__(self, robot) -> None:
        self.robot = robot
        self.shoulders = [robot.joint_index(f"{s}_shoulder_pitch_joint") for s in ("left", "right")]
        self.elbows = [robot.joint_index(f"{s}_elbow_joint") for s in ("left", "right")]

    def command(self, t_s: float, state: RobotState) -> JointCommand:
        q = self.robot.default_q.copy()
        phase = 2 * np.pi * WAVE_HZ * t_s
        q[self.shoulders] += ARM_WAVE_RAD * np.sin(phase) * np.array([1.0, -1.0])
        q[self.elbows] += 0.5 * ARM_WAVE_RAD * (1 - np.cos(phase))
        q = np.clip(q, self.robot.q_min, self.robot.q_max)  # never ask for more than allowed
        return JointCommand.position(self.robot, q)  # the config's standby gains


def drive(backend: RobotBackend, controller: ArmWave, duration_s: float) -> dict[str, float]:
    dt = backend.robot.control_dt_s
    t0 = time.monotonic()
    worst = 0.0
    for k in range(int(round(duration_s / dt))):
        state = backend.read_state()
        cmd = controller.command(k * dt, state)
        backend.write_command(cmd)
        worst = max(worst, float(np.abs(cmd.q_rad - state.q_rad).max()))
        if backend.lockstep:
            backend.advance(dt)
        else:
            time.sleep(max(0.0, t0 + (k + 1) * dt - time.monotonic()))
    final = backend.read_state()
    height = final.root.pos_m[2] if final.root is not None else float("nan")
    return {"wall_s": time.monotonic() - t0, "max_tracking_error_rad": worst,
            "pelvis_height_m": float(height)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hal", default="mujoco", choices=("mujoco", "mock"))
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--realtime", action="store_true", help="mujoco: pace to the wall clock")
    args = parser.parse_args()
    robot = load_robot_config()
    options = {"lockstep": False} if args.realtime and args.hal == "mujoco" else {}
    with create_backend(args.hal, robot, **options) as backend:
        result = drive(backend, ArmWave(robot), args.duration)
    print(f"{args.hal}: {args.duration:.1f} s of arm waving in {result['wall_s']:.2f} s wall; "
          f"max tracking error {result['max_tracking_error_rad']:.3f} rad; "
          f"pelvis at {result['pelvis_height_m']:.3f} m; motors left in damping")


if __name__ == "__main__":
    main()
