"""``rbfm-sdk run``: the closed loop — planner + tracker on a HAL backend, with commands.

    rbfm-sdk run --hal mujoco --lockstep --text "walk forward" --duration 20
    rbfm-sdk run --hal mujoco --target circle:radius=1,period=20 --duration 40
    rbfm-sdk run --hal can --lockstep --duration 2          # emulated MIT motors, virtual bus
    rbfm-sdk run --hal mock --lockstep --duration 3 --profile   # where a tick's time goes

A moving ``--target`` runs localisation (``--localization``, :mod:`rbfm_sdk.runtime.reaching`):
emulated trackers by default, a real pose stream with ``tcp:HOST:PORT``.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from rbfm_sdk.commands import _refusals as refuse
from rbfm_sdk.commands._hal_args import add_hal_arguments, backend_options
from rbfm_sdk.commands._run_console import StatusLine, print_profile, print_summary

HELP = "run the closed loop (planner + tracker) on a backend, with text/target commands"
EXIT_CLEAN, EXIT_FAULT, EXIT_REFUSED = 0, 1, 2
EPILOG = """\
exit status (docs/exit_codes.md):
  0    a clean run: it ran its duration (or was stopped by a command) with no fault
  1    the run ended in a fault (a fall or any other: joint velocity, planner
       starvation, stale state, ...): the robot was damped; summary.json says which;
       or the supervisor refused to engage (a motor too hot)
  2    refused input: a bad flag or config, a missing bundle, an unknown backend
       (one line on stderr, before any model loads or the robot starts), or an
       SDK error
  130  interrupted (Ctrl-C, SIGTERM): the robot was damped
"""
#: the flag that sets each config field (errors name the flag, not the field)
FLAG_OF_FIELD = {
    "RunConfig.duration_s": "--duration", "RunConfig.torch_threads": "--threads",
    "RunConfig.port": "--port", "RunConfig.rt_priority": "--rt-priority",
    "RunConfig.cmd_vel": "--cmd-vel", "RunConfig.text": "--text", "RunConfig.robot": "--robot",
    "RunConfig.hal": "--hal", "RunConfig.reference_fps": "--fps",
    "RunConfig.reference_quat_order": "--quat-order",
    "ReplanConfig.n_buf": "--n-buf", "ReplanConfig.lockstep_latency_ticks": "--latency-ticks",
    "ReplanConfig.timeout_s": "--planner-timeout", "ReplanConfig.seed": "--seed",
    "EnsembleConfig.act_m": "--act-m", "EnsembleConfig.mode": "--ensemble",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rbfm_sdk.config_checks import MAX_DURATION_S
    from rbfm_sdk.runtime.clock import DEFAULT_RT_PRIORITY
    from rbfm_sdk.runtime.commands import DEFAULT_PORT

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    add_hal_arguments(parser)
    parser.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path")
    parser.add_argument("--bundle", default=None,
                        help="model bundle directory (default: the shipped demo bundle)")
    parser.add_argument("--engine", default="auto", choices=("auto", "torchscript", "onnx"),
                        help="inference engine (auto: ONNX Runtime where the bundle has "
                             "parity-checked ONNX models, else TorchScript)")
    parser.add_argument("--text", default=None, help='text command, e.g. "walk forward"')
    parser.add_argument("--script", default=None,
                        help='timed text commands "SECONDS:text;…", '
                             'e.g. "0:walk forward;5:turn left"')
    parser.add_argument("--policy", default=None, metavar="NAME|SPEC.yaml",
                        help="drive an RL velocity policy instead of the planner + tracker "
                             "(shipped: holosoma-loco; or your own spec YAML)")
    parser.add_argument("--cmd-vel", default=None, metavar="VX,VY,WZ",
                        help="--policy: velocity command (m/s, m/s, rad/s, heading frame; "
                             "default 0,0,0); change it live with `rbfm-sdk send --cmd-vel` "
                             "or by --script 'T:cmd_vel=VX,VY,WZ'")
    parser.add_argument("--target", default=None, metavar="SPEC",
                        help="reaching target in the robot world (origin at the initial "
                             "footprint, x ahead; m, s since the start): KIND:NAME=VALUE,... "
                             "with KIND circle, figure8, random_walk, recorded (path=FILE), "
                             "static (x=,y=,z=), e.g. circle:radius=1,period=20 or "
                             "static:x=0.5,y=-0.2,z=1.0")
    parser.add_argument("--localization", default="auto", metavar="MODE",
                        help="pelvis pose and target source: auto (default: emulated for a "
                             "moving target, else off), off (simulator ground truth), "
                             "emulated (emulated trackers: noise, latency, dropouts of the "
                             "localisation YAML; in real time over loopback TCP), "
                             "tcp:HOST:PORT (a pose stream, --realtime; token from the "
                             "YAML's token_env variable)")
    parser.add_argument("--localization-config", default=None, metavar="NAME|YAML",
                        help="localisation config (default g1_29dof_localization)")
    parser.add_argument("--dropout", action="append", default=[], metavar="START:DURATION",
                        help="emulated localisation: both trackers silent from START s for "
                             "DURATION s; repeatable")
    parser.add_argument("--no-reach-refine", action="store_true",
                        help="leave the planned arm as planned near a target (default: arm IK "
                             "from the measured body closes a reach in range; "
                             "rbfm_sdk.runtime.reach_refine)")
    parser.add_argument("--reach-radius", type=refuse.positive(10.0, "m"), default=None,
                        metavar="M",
                        help="reaching success: palm within M of the target (default 0.15)")
    parser.add_argument("--reach-within", type=refuse.positive(MAX_DURATION_S, "s"),
                        default=None, metavar="S",
                        help="reaching success: first within the radius by S s (default 5)")
    parser.add_argument("--seed", type=int, default=0,
                        help="planner sampling and emulated tracker noise seed (default 0)")
    parser.add_argument("--duration", type=float, default=10.0,
                        help=f"seconds (default 10; at most {MAX_DURATION_S:g})")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="lockstep", action="store_false",
                      help="wall-clock 50 Hz deadlines (default, except --hal can on the "
                           "virtual bus, which is lockstep only)")
    mode.add_argument("--lockstep", dest="lockstep", action="store_true",
                      help="step the emulator in lockstep (deterministic, as fast as it goes)")
    parser.set_defaults(lockstep=None)
    parser.add_argument("--push", action="append", default=[], metavar="T[:BODY[:FX,FY,FZ[:DUR]]]",
                        help="push at T s (default torso_link, 100,0,0 N, 0.1 s); repeatable")
    parser.add_argument("--reference", default=None, metavar="MOTION",
                        help="track this motion with no planner (the open-loop baseline): a "
                             "corpus .npz ('frames' (T, 36)), a LAFAN1 .csv, a GMR .pkl or a "
                             "BeyondMimic .npz")
    parser.add_argument("--fps", dest="reference_fps", type=refuse.positive(1000.0, "Hz"),
                        default=None, metavar="N",
                        help="--reference: the file's frame rate, overriding the file and the "
                             "format's convention (LAFAN1 CSV 30; GMR pkl and npz carry "
                             "theirs; or a sidecar FILE.json {\"fps\": N}); docs/motion_files.md")
    parser.add_argument("--quat-order", dest="reference_quat_order", choices=("wxyz", "xyzw"),
                        default=None, help="--reference: the root quaternion's component "
                                           "order in the file (default the format's: xyzw "
                                           "for CSV and GMR pkl, wxyz for npz)")
    parser.add_argument("--tracker", default=None, metavar="NAME|SPEC.yaml",
                        help="track the reference (--reference or the planner's) with a "
                             "reference-driven policy spec instead of the bundle's tracker "
                             "(shipped: twist2; docs/policies.md)")
    parser.add_argument("--tracker-model", default=None, metavar="PATH",
                        help="--tracker: your copy of the policy's model file (sha256 "
                             "checked; default: the spec's source, e.g. $RBFM_TWIST2_MODEL)")
    parser.add_argument("--video", default=None, metavar="OUT.mp4",
                        help="record a video (lockstep runs only)")
    parser.add_argument("--worker", choices=("process", "thread"), default="process",
                        help="where the planner runs (default: its own process)")
    parser.add_argument("--ensemble", choices=("act", "crossfade", "latest"),
                        default="crossfade", help="how overlapping chunks blend "
                        "(default crossfade)")
    parser.add_argument("--act-m", type=float, default=0.01, help="ACT weight decay m")
    parser.add_argument("--n-buf", type=int, default=10, help="replan below this many frames")
    parser.add_argument("--latency-ticks", type=refuse.latency_ticks, default="3",
                        metavar="N|measured",
                        help="lockstep: modelled planner latency in ticks (default 3)")
    parser.add_argument("--planner-timeout", type=float, default=1.0,
                        help="real time: seconds without a reply before it is a failure "
                             "(lockstep waits up to 30 s)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the planner")
    parser.add_argument("--port", type=refuse.port, default=DEFAULT_PORT,
                        help=f"live command port on 127.0.0.1 (default {DEFAULT_PORT}; 0: any)")
    parser.add_argument("--no-listen", action="store_true", help="no live command channel")
    parser.add_argument("--out", default=None, help="run directory (default runs/<time>)")
    parser.add_argument("--rt-priority", type=refuse.rt_priority, default=DEFAULT_RT_PRIORITY,
                        metavar="N",
                        help="real time: the loop's thread under SCHED_FIFO priority N where "
                             f"the OS permits it (default {DEFAULT_RT_PRIORITY}; 0: normal "
                             "scheduling)")
    parser.add_argument("--no-idle-spinner", action="store_true",
                        help="real time: let the loop's CPU halt between ticks (default: where "
                             "the loop has a CPU to itself, a SCHED_IDLE spinner keeps it "
                             "busy, below every other task; it costs that CPU's power)")
    parser.add_argument("--view", nargs="?", type=int, const=8080, default=None,
                        metavar="PORT",
                        help="show the run in the browser on 127.0.0.1:PORT (default 8080; "
                             "0: any free port): the measured robot, the plan as a ghost, the "
                             "target, timing plots; needs pip install \"rbfm-sdk[view]\"")
    parser.add_argument("--profile", action="store_true",
                        help="time every stage of every tick (read, measure, reference, "
                             "observe, infer, feedforward, safety, write, ...): p50/p99/max "
                             "in summary.json 'profile' and on the console, with the "
                             "start-up stages; per-tick rows in profile.npz")


def parse_dropout(spec: str, run_s: float = math.inf) -> Any:
    """``START:DURATION`` (s) → :class:`~rbfm_sdk.localization.emulator.Dropout`, START
    within the run's ``run_s``."""
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.localization.emulator import Dropout

    start, _, dur = spec.partition(":")
    try:
        start_s, dur_s = float(start), float(dur)
        if not (0 <= start_s < run_s and 0 < dur_s < math.inf):
            raise ValueError
    except ValueError:
        raise ConfigError(f"--dropout {spec!r}: expected START:DURATION in s, finite, with "
                          f"START in [0, {run_s:g}) (the run) and DURATION > 0, e.g. 20:1"
                          ) from None
    return Dropout(start_s=start_s, duration_s=dur_s)


def build_reaching(args: argparse.Namespace) -> Any:
    """The :class:`~rbfm_sdk.runtime.reaching.ReachingConfig` of the arguments, or ``None``
    when no reaching option is given."""
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.localization.config import DEFAULT_LOCALIZATION
    from rbfm_sdk.localization.targets import ReachCriteria
    from rbfm_sdk.runtime.commands import TARGET_MAX_M
    from rbfm_sdk.runtime.reaching import ReachingConfig

    if args.target is None and args.localization == "auto" and not args.dropout:
        return None
    try:
        reaching = ReachingConfig(
            target=args.target, localization=args.localization,
            localization_config=args.localization_config or DEFAULT_LOCALIZATION,
            dropouts=tuple(parse_dropout(d, args.duration) for d in args.dropout),
            seed=args.seed,
            radius_m=ReachCriteria.radius_m if args.reach_radius is None else args.reach_radius,
            within_s=ReachCriteria.within_s if args.reach_within is None else args.reach_within)
    except ConfigError as exc:
        if str(exc).startswith("target "):
            raise ConfigError(f"--target {args.target!r}: {exc}") from None
        raise
    if args.target is not None:
        refuse.check_target_bounds(args.target, args.duration, TARGET_MAX_M)
    return reaching


def resolve_lockstep(args: argparse.Namespace) -> bool:
    """``--lockstep``/``--realtime`` as given; by default real time, except the emulated
    CAN motor bank (``--hal can`` on the virtual bus), which only runs in lockstep."""
    if args.lockstep is not None:
        return bool(args.lockstep)
    return args.hal == "can" and args.can_interface == "virtual"


def build_config(args: argparse.Namespace) -> Any:
    """The run's :class:`~rbfm_sdk.runtime.run_config.RunConfig`; every value checked here,
    before any model loads or the robot starts (errors name the flag)."""
    from rbfm_sdk.runtime.chunks import EnsembleConfig
    from rbfm_sdk.runtime.commands import parse_cmd_vel
    from rbfm_sdk.runtime.reach_refine import ReachRefineConfig
    from rbfm_sdk.runtime.replan import ReplanConfig
    from rbfm_sdk.runtime.run_config import RunConfig, check_duration_s

    out = args.out or str(Path("runs") / time.strftime("%Y%m%d-%H%M%S"))
    lockstep = resolve_lockstep(args)
    with refuse.flags_named(FLAG_OF_FIELD):
        check_duration_s(args.duration)  # first: pushes, dropouts and targets are within it
        ensemble = EnsembleConfig(mode=args.ensemble, act_m=args.act_m)
        replan = ReplanConfig(n_buf=args.n_buf, lockstep_latency_ticks=args.latency_ticks,
                              timeout_s=args.planner_timeout, seed=args.seed)
        config = RunConfig(
            hal=args.hal, hal_options=backend_options(args, {"lockstep": lockstep}),
            robot=args.robot, lockstep=lockstep, duration_s=args.duration,
            text=args.text, script=args.script, reaching=build_reaching(args),
            worker=args.worker, torch_threads=args.threads, ensemble=ensemble, replan=replan,
            pushes=tuple(refuse.push_from_spec(p, args.duration) for p in args.push),
            port=None if args.no_listen else args.port, out_dir=out, video=args.video,
            rt_priority=args.rt_priority or None, reference=args.reference,
            reference_fps=args.reference_fps, reference_quat_order=args.reference_quat_order,
            policy=args.policy,
            cmd_vel=parse_cmd_vel(args.cmd_vel) if args.cmd_vel else (0.0, 0.0, 0.0),
            profile=args.profile, idle_spinner=not args.no_idle_spinner,
            reach_refine=None if args.no_reach_refine else ReachRefineConfig())
    refuse.check_push_bodies(config.pushes, args.push, config.hal, config.hal_options)
    if args.script:
        refuse.check_script(args.script, args.duration)
    if args.video:
        refuse.check_writable_dir(Path(args.video).parent, "--video")
    refuse.check_writable_dir(out, "--out")  # last: nothing else can refuse after it
    return config


def run(args: argparse.Namespace) -> int:
    if args.video and not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless video; before mujoco is imported
    from rbfm_sdk.runtime.profile import StartupTimer
    from rbfm_sdk.runtime.runner import Runtime, resolve_bundle

    config = build_config(args)
    models: Any = None if config.policy else resolve_bundle(
        args.bundle, preload_text=bool(args.text or args.script), engine=args.engine)
    if args.tracker or args.tracker_model:
        from rbfm_sdk.errors import ConfigError
        from rbfm_sdk.runtime.models_source import SpecTrackerModels

        if models is None or not args.tracker:
            raise ConfigError("--tracker NAME (with --tracker-model PATH) replaces the "
                              "bundle's tracker: it takes --reference or --text, not --policy")
        models = SpecTrackerModels(bundle=models, spec=args.tracker, model=args.tracker_model,
                                   robot=config.robot)
    page = _open_view(args.view, config.robot)  # before the robot starts: a bad port stops here
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with Runtime(config, models, startup=StartupTimer.from_process_start()) as rt:
            if rt.server is not None:
                print(f"rbfm-sdk run: commands on 127.0.0.1:{rt.server.port} "
                      f"(rbfm-sdk send --port {rt.server.port} \"...\")", file=sys.stderr)
            status = StatusLine(rt) if not config.lockstep else None
            view = _attach_view(page, rt)
            try:
                summary = rt.run()
            finally:
                if status is not None:
                    status.stop()
                if view is not None:
                    view.close()
    finally:
        if page is not None:
            page.close()
    print_summary(summary, config.out_dir)
    if not summary.get("faults") and "PASSIVE->RAMP" not in summary.get("transitions", ()):
        print("  the robot never engaged: the supervisor refused (events.jsonl, "
              "engage_refused)")
    if config.profile:
        print_profile(summary)
    return exit_status(summary)


def exit_status(summary: dict[str, Any]) -> int:
    """:data:`EXIT_CLEAN` for a run that engaged and had no fault, else :data:`EXIT_FAULT`
    (a fall or any other fault: the supervisor damped the robot; or it never engaged: the
    supervisor refused to, e.g. a motor too hot)."""
    engaged = "PASSIVE->RAMP" in summary.get("transitions", ())
    faults = summary.get("faults", 0) + summary.get("falls", 0)
    return EXIT_CLEAN if engaged and faults == 0 else EXIT_FAULT


def _open_view(port: int | None, robot: str) -> Any:
    """``--view``: the browser page (:mod:`rbfm_sdk.view`), or ``None`` without it."""
    if port is None:
        return None
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.view.app import ViewPage

    page = ViewPage(load_robot_config(robot), port, title="rbfm-sdk run")
    print(f"rbfm-sdk run: view on {page.url}", file=sys.stderr, flush=True)
    return page


def _attach_view(page: Any, rt: Any) -> Any:
    if page is None:
        return None
    from rbfm_sdk.view.app import LiveView

    view = LiveView(page)
    view.attach(rt)
    return view


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
