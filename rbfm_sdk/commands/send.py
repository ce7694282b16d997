"""``rbfm-sdk send``: change the command of a running ``rbfm-sdk run``.

Prints the run's answer as JSON on stdout and, on stderr, what it means: ``accepted (seq
3): takes effect at tick 301 (6.02 s of run time)`` or ``refused: <why>`` (exit 1). A bad
flag is a one-line error naming it (exit 2)."""

from __future__ import annotations

import argparse
import json
import math
import sys

HELP = "send a text/target/cmd_vel/stop command to a running `rbfm-sdk run`"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rbfm_sdk.runtime.command_wire import DEADLINE_MAX_S, DEFAULT_PORT, TOKEN_ENV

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
    parser.add_argument("--timeout", type=float, default=2.0,
                        help=f"seconds to wait for the answer, in (0, {DEADLINE_MAX_S:g}]; a "
                             f"text the run cannot encode within it is refused (default 2)")
    parser.add_argument("--token", default=None,
                        help=f"the run's shared command token (default: the {TOKEN_ENV} "
                             f"environment variable, which keeps it out of the process list)")


def build_message(args: argparse.Namespace) -> dict:
    """The message of ``args``; :class:`~rbfm_sdk.errors.ConfigError` names a bad flag."""
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.command_model import TARGET_MAX_M, parse_cmd_vel

    message: dict = {}
    if args.text is not None:
        if not args.text.strip():
            raise ConfigError("text: empty; give the command, e.g. \"wave right hand\"")
        message["text"] = args.text
    if args.clear_text:
        message["text"] = None
    if args.target is not None:
        if not all(math.isfinite(v) and abs(v) <= TARGET_MAX_M for v in args.target):
            raise ConfigError(f"--target {' '.join(f'{v:g}' for v in args.target)}: three "
                              f"finite numbers in [-{TARGET_MAX_M:g}, {TARGET_MAX_M:g}] "
                              f"(m, world)")
        message["target"] = list(args.target)
    if args.clear_target:
        message["target"] = None
    if args.cmd_vel is not None:
        try:
            message["cmd_vel"] = list(parse_cmd_vel(args.cmd_vel))
        except ConfigError as exc:
            raise ConfigError(f"--cmd-vel: {exc}") from None
    if args.stop:
        message["stop"] = True
    if not message:
        raise ConfigError("nothing to send: give a text, --target X Y Z, --cmd-vel VX,VY,WZ, "
                          "--clear-text, --clear-target or --stop")
    return message


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.runtime.command_client import (
        check_port,
        check_timeout,
        describe_answer,
        send_command,
    )

    timeout_s = check_timeout(args.timeout, "--timeout")
    port = check_port(args.port, "--port")
    message = build_message(args)
    answer = send_command(message, port=port, timeout_s=timeout_s, token=args.token)
    if not answer.get("ok"):
        print(f"rbfm-sdk send: {describe_answer(answer)}", file=sys.stderr)
        return 1
    print(json.dumps(answer))
    print(f"rbfm-sdk send: {describe_answer(answer)}", file=sys.stderr)
    return 0
