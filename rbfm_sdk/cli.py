"""``rbfm-sdk`` command line. Verbs are thin modules in :mod:`rbfm_sdk.commands`, each with
``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``; heavy imports happen in run()."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from rbfm_sdk import __version__
from rbfm_sdk.errors import RbfmError

# verb -> module in rbfm_sdk.commands (kept as names so --help imports no torch/mujoco)
VERBS = ("stand", "run", "send", "teleop", "export", "inspect", "bench", "train", "eval",
         "report", "replay", "view")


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
    parser = argparse.ArgumentParser(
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
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args._run(args) or 0)
    except RbfmError as exc:
        print(f"rbfm-sdk {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rbfm-sdk {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
