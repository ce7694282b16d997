"""``rbfm-sdk send``: change the command of a running ``rbfm-sdk run``."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "send a text/target/cmd_vel/stop command to a running `rbfm-sdk run`"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rbfm_sdk.runtime.commands import DEFAULT_PORT, TOKEN_ENV

    parser.add_argument("text", nargs="?", default=None, help='e.g. "wave right hand"')
    parser.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="target position (m, world frame)")
    parser.add_argument("--cmd-vel", default=None, metavar="VX,VY,WZ",
                        help="velocity command of a --policy run (m/s, m/s, rad/s)")
    parser.add_argument("--clear-text", action="store_true", help="drop the text condition")
    parser.add_argument("--clear-target", action="store_true", help="drop the target")
    parser.add_argument("--stop", action="store_true", help="stop the run (ramp, then damp)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"the run's command port (default {DEFAULT_PORT})")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds")
    parser.add_argument("--token", default=None,
                        help=f"the run's shared command token (default: the {TOKEN_ENV} "
                             f"environment variable, which keeps it out of the process list)")


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.commands import parse_cmd_vel, send_command

    message: dict = {}
    if args.text is not None:
        message["text"] = args.text
    if args.clear_text:
        message["text"] = None
    if args.target is not None:
        message["target"] = list(args.target)
    if args.clear_target:
        message["target"] = None
    if args.cmd_vel is not None:
        message["cmd_vel"] = list(parse_cmd_vel(args.cmd_vel))
    if args.stop:
        message["stop"] = True
    if not message:
        raise ConfigError("nothing to send: give a text, --target X Y Z, --cmd-vel VX,VY,WZ, "
                          "--clear-text, --clear-target or --stop")
    answer = send_command(message, port=args.port, timeout_s=args.timeout, token=args.token)
    if not answer.get("ok"):
        print(f"rbfm-sdk send: refused: {answer.get('error')}", file=sys.stderr)
        return 1
    print(json.dumps(answer))
    return 0
