"""``rbfm-sdk`` command line. Verbs are thin modules in :mod:`rbfm_sdk.commands`, each with
``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``; heavy imports happen in run().

Refused input — a flag argparse rejects or an :class:`~rbfm_sdk.errors.RbfmError` — is one
line on stderr and exit status 2 (``docs/exit_codes.md``); :func:`main` returns the status
rather than exiting, so it can be called in-process."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import NoReturn

from rbfm_sdk import __version__
from rbfm_sdk.errors import RbfmError

# verb -> module in rbfm_sdk.commands (kept as names so --help imports no torch/mujoco)
VERBS = ("stand", "run", "send", "teleop", "export", "inspect", "bench", "train", "eval",
         "report", "replay", "view")


#: the exit status of refused input (see docs/exit_codes.md)
EXIT_REFUSED = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A command line argparse refused: its one-line message, ``PROG: error: ...``."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line raised as :class:`UsageError` (not the
    usage text and ``sys.exit``), so that :func:`main` prints one line and returns 2."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message} (see {self.prog} --help)")


QUIET_LOGGERS = ("OpenGL",)  # third-party loggers held at WARNING unless --verbose


def _available_verbs() -> list[str]:
    found = []
    for verb in VERBS:
        try:
            importlib.import_module(f"rbfm_sdk.commands.{verb}")
        except ModuleNotFoundError as exc:
            if exc.name != f"rbfm_sdk.commands.{verb}":
                raise
            continue
        found.append(verb)
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rbfm-sdk",
        description="Run the ReactiveBFM planner + tracker on a Unitree G1 (emulated or real).",
    )
    parser.add_argument("--version", action="version", version=f"rbfm-sdk {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb in _available_verbs():
        module = importlib.import_module(f"rbfm_sdk.commands.{verb}")
        p = sub.add_parser(verb, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return EXIT_REFUSED
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not args.verbose:  # libraries' INFO chatter (PyOpenGL's on mujoco's import) is noise
        for name in QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.WARNING)
    try:
        return int(args._run(args) or 0)
    except RbfmError as exc:
        print(f"rbfm-sdk {args.verb}: error: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt:
        print(f"rbfm-sdk {args.verb}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
