"""``rbfm-sdk teleop``: drive a running ``rbfm-sdk run`` from the keyboard (key map:
:mod:`rbfm_sdk.teleop`), through the same command socket as ``rbfm-sdk send``."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

HELP = "drive a running `rbfm-sdk run` from the keyboard (text presets or velocity; x stops)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rbfm_sdk.runtime.commands import DEFAULT_PORT, TOKEN_ENV
    from rbfm_sdk.teleop import MODES

    parser.add_argument("--mode", choices=MODES, default="text",
                        help="text: keys send preset texts (a planner run); velocity: keys "
                             "step --cmd-vel (a --policy run)")
    parser.add_argument("--step", type=float, default=0.1,
                        help="velocity mode: m/s or rad/s a key press (default 0.1)")
    parser.add_argument("--preset", action="append", default=[], metavar="KEY=TEXT",
                        help="text mode: add or replace a key's text, e.g. '6=walk in a circle'")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"the run's command port (default {DEFAULT_PORT})")
    parser.add_argument("--timeout", type=float, default=2.0,
                        help="seconds to wait for each answer (default 2)")
    parser.add_argument("--token", default=None,
                        help=f"the run's shared command token (default: the {TOKEN_ENV} "
                             f"environment variable)")


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.errors import ConfigError, RbfmError
    from rbfm_sdk.runtime.commands import send_command
    from rbfm_sdk.teleop import QUIT_KEYS, STOP_KEY, Teleop, parse_preset

    if not 1 <= args.port <= 65535:
        raise ConfigError(f"--port {args.port}: must be in [1, 65535]")
    if not 0 < args.timeout <= 60:
        raise ConfigError(f"--timeout {args.timeout}: must be in (0, 60] s")
    teleop = Teleop(mode=args.mode, step=args.step)
    teleop.texts.update(parse_preset(p) for p in args.preset)
    fd = sys.stdin.fileno()
    with _cbreak(fd):  # before the help: a key typed after it is read at once
        print(teleop.help(), flush=True)
        for key in _keys(fd):
            if key in QUIT_KEYS:
                break
            message = teleop.message(key)
            if message is None:
                continue
            try:
                answer = send_command(message, port=args.port, timeout_s=args.timeout,
                                      token=args.token)
            except RbfmError as exc:  # the run is gone: nothing left to drive
                print(f"rbfm-sdk teleop: {exc}", file=sys.stderr, flush=True)
                return 1
            print(_status(message, answer), flush=True)
            if key == STOP_KEY and answer.get("ok"):
                return 0  # the run is stopping
    return 0


def _status(message: dict[str, Any], answer: dict[str, Any]) -> str:
    what = ", ".join(f"{k}={v}" for k, v in message.items())
    if not answer.get("ok"):
        return f"{what}: refused: {answer.get('error')}"
    extra = {k: v for k, v in answer.items() if k != "ok"}
    return f"{what}: accepted" + (f" {extra}" if extra else "")


def _keys(fd: int) -> Iterator[str]:
    """Single key presses from ``fd``: a terminal in cbreak mode gives each at once, a
    stream its characters (newlines skipped)."""
    while True:
        raw = os.read(fd, 1)
        if not raw:
            return  # end of input
        key = raw.decode(errors="replace")
        if key not in "\r\n":
            yield key


@contextlib.contextmanager
def _cbreak(fd: int) -> Iterator[None]:
    """A terminal in cbreak mode (keys without Enter, no echo), restored on exit; anything
    else as it is."""
    if not os.isatty(fd):
        yield
        return
    import termios
    import tty

    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
