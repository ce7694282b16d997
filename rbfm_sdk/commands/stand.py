"""``rbfm-sdk stand``: ramp to the default pose with ruckig, hold it with PD, end in damping."""

from __future__ import annotations

import argparse
import dataclasses
import time

from rbfm_sdk.commands import _refusals as refuse
from rbfm_sdk.commands._hal_args import add_hal_arguments, backend_options

HELP = "bring the robot to the default standing pose (jerk-limited ramp), hold it, then damp"
EPILOG = """\
exit status (docs/exit_codes.md):
  0    the stand ran its duration
  1    it ended early: a fall, a fault (the robot was damped), or the supervisor
       refused to engage
  2    refused input: a bad flag (one line on stderr, before the robot starts), or
       an SDK error
  130  interrupted (Ctrl-C): the robot was damped
"""
#: the flag that sets each config field (errors name the flag, not the field)
FLAG_OF_FIELD = {"StandConfig.duration_s": "--duration", "StandConfig.video_fps": "--video-fps",
                 "StandConfig.max_vel_rad_s": "--max-vel"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    add_hal_arguments(parser)
    parser.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S",
                        help="seconds from the first tick, ramp included (default: 60)")
    parser.add_argument("--realtime", action="store_true",
                        help="emulator: physics paced to the wall clock (default: lockstep)")
    parser.add_argument("--initial-pose", choices=("zero", "default"), default="zero",
                        help="simulated backends: pose to start from (default: zero, all "
                             "joints 0, feet on the floor, so the ramp has work to do)")
    parser.add_argument("--gantry", action="store_true",
                        help="emulator: hang the robot on an elastic band (as Unitree's sim)")
    parser.add_argument("--max-vel", type=float, default=None, metavar="RAD_S",
                        help="ramp velocity limit (default: 1.0 rad/s)")
    parser.add_argument("--video-fps", type=float, default=None, metavar="FPS",
                        help="emulator: also write <out>/stand.gif at FPS (offscreen; needs "
                             "MUJOCO_GL=egl or osmesa)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="run directory for summary.json + stand_ticks.npz "
                             "(default: runs/stand-<time>)")


def run(args: argparse.Namespace) -> int:
    import os

    if args.video_fps and not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported
    import numpy as np

    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.hal import backend_class, create_backend
    from rbfm_sdk.stand import StandConfig, run_stand

    with refuse.flags_named(FLAG_OF_FIELD):  # first: nothing loaded yet
        config = StandConfig(duration_s=args.duration, video_fps=args.video_fps,
                             **({} if args.max_vel is None else {"max_vel_rad_s": args.max_vel}))
    out = args.out or f"runs/stand-{time.strftime('%Y%m%d-%H%M%S')}"
    refuse.check_writable_dir(out, "--out")
    robot = load_robot_config(args.robot)
    valid = {f.name for f in dataclasses.fields(backend_class(args.hal).Options)}
    wanted: dict[str, object] = {}
    if args.initial_pose == "zero":
        wanted["initial_q_rad"] = np.zeros(robot.n_joints)
    if args.realtime:
        if "lockstep" not in valid:
            raise ConfigError(f"--realtime: backend {args.hal!r} has no lockstep option")
        wanted["lockstep"] = False
    if args.gantry:
        if "elastic_band" not in valid:
            raise ConfigError(f"--gantry: backend {args.hal!r} has no elastic band")
        from rbfm_sdk.hal.mujoco_backend import ElasticBand

        wanted["elastic_band"] = ElasticBand()
    options = backend_options(args, wanted)
    with create_backend(args.hal, robot, **options) as backend:
        summary = run_stand(backend, config, out)
    z = summary.min_pelvis_height_m
    print(f"stand on {summary.backend} ({'lockstep' if summary.lockstep else 'real time'}): "
          f"{summary.duration_s:.2f} s in {summary.wall_s:.2f} s wall, ramp {summary.ramp_s:.2f} s")
    print(f"  min pelvis height {'n/a' if z is None else f'{z:.4f} m'}, falls {summary.falls}, "
          f"final max joint error {summary.final_max_joint_error_rad:.4f} rad "
          f"({summary.final_worst_joint}), max tilt {summary.max_tilt_rad:.3f} rad")
    if summary.realtime_factor is not None:
        print(f"  real-time factor {summary.realtime_factor:.3f}, late ticks {summary.late_ticks}")
    print(f"  ended in damping: {summary.ended_in_damping} ({summary.stop_reason}); "
          f"wrote {out}/summary.json")
    return exit_code(summary)


def exit_code(summary) -> int:  # noqa: ANN001
    """0 only for a stand that ran its duration: a fall, a fault, a refusal or an error is 1
    (scripts and CI must not read a damped robot as a success)."""
    return 0 if summary.falls == 0 and summary.stop_reason == "duration reached" else 1
