"""``rbfm-sdk view``: a recorded run (its ``run.mcap``) played back in the browser page that
``rbfm-sdk run --view`` shows live.

    rbfm-sdk view runs/20261217-231500                 # http://127.0.0.1:8080, until Ctrl-C
    rbfm-sdk view runs/20261217-231500 --port 0 --for 60

The robot from the measured state, the reference the run followed next as a ghost, the
target, the timing plots; play / pause, a time slider and the speed in the page. A recording
cut short (a SIGKILL, a power loss) opens up to its last flushed chunk
(:mod:`rbfm_sdk.view.app`; needs ``pip install "rbfm-sdk[view]"``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any

HELP = "play a recorded run (RUN_DIR/run.mcap) back in the browser (needs rbfm-sdk[view])"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory holding run.mcap")
    parser.add_argument("--port", type=int, default=8080,
                        help="serve on 127.0.0.1:PORT (default 8080; 0: any free port)")
    parser.add_argument("--for", dest="for_s", type=float, default=None, metavar="S",
                        help="serve for S seconds, then exit (default: until Ctrl-C)")
    parser.add_argument("--paused", action="store_true", help="open paused at the start")


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.recording import read_recording
    from rbfm_sdk.view.app import Playback, ViewPage, check_port, require_viser

    path = Path(args.run_dir) / "run.mcap"
    if not path.is_file():
        raise ConfigError(f"{path}: no such recording (a run directory has run.mcap)")
    require_viser()
    check_port(args.port, "--port")
    recording = read_recording(path)
    if "run" not in recording.metadata:
        raise ConfigError(f"{path}: not a run recording (no 'run' metadata record): "
                          f"{recording.truncated or 'empty'}")
    robot = (recording.metadata["run"].get("config") or {}).get("robot") or "g1_29dof"
    page = ViewPage(load_robot_config(robot), args.port, title=f"rbfm-sdk view {args.run_dir}",
                    option="--port")
    before = signal.signal(signal.SIGTERM, _raise_interrupt)  # closes the page as Ctrl-C does
    playback = None
    try:
        playback = Playback(page, recording).start(play=not args.paused)
        print(f"rbfm-sdk view: {path} ({playback.state}, {len(playback.tick)} ticks, "
              f"{playback.t_s[-1]:.2f} s) on {page.url}", file=sys.stderr, flush=True)
        until = None if args.for_s is None else time.monotonic() + args.for_s
        while until is None or time.monotonic() < until:
            time.sleep(0.2 if until is None else max(0.0, min(0.2, until - time.monotonic())))
    finally:
        signal.signal(signal.SIGTERM, before)
        if playback is not None:
            playback.close()
        page.close()
    return 0


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
