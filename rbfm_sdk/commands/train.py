"""``rbfm-sdk train``: build corpora and train models.

Subcommands are recipe modules with ``HELP``, ``add_arguments(parser)`` and ``run(args)``,
looked up by name in :data:`RECIPES` and imported only when present; a recipe whose module
is not in this build (e.g. ``tracker`` before its recipe lands) answers cleanly with
"not available in this build". To add one, create the module and list it here.
"""

from __future__ import annotations

import argparse
import importlib
import sys

HELP = "build a motion corpus or train a model (planner; tracker where available)"

# subcommand -> module providing HELP, add_arguments(parser), run(args)
RECIPES = {
    "corpus": "rbfm_sdk.training.corpus_cli",
    "planner": "rbfm_sdk.training.planner_cli",
    "tracker": "rbfm_sdk.training.tracker_cli",
}


def _module(name: str):  # noqa: ANN202 - a recipe module or None
    try:
        return importlib.import_module(RECIPES[name])
    except ModuleNotFoundError as exc:
        if exc.name != RECIPES[name]:
            raise
        return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="recipe", required=True, metavar="WHAT")
    for name in RECIPES:
        module = _module(name)
        if module is None:
            p = sub.add_parser(name, help=f"{name}: not available in this build")
            p.set_defaults(_recipe_run=_unavailable(name))
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_recipe_run=module.run)


def _unavailable(name: str):  # noqa: ANN202
    def run(args: argparse.Namespace) -> int:
        print(f"rbfm-sdk train {name}: not available in this build", file=sys.stderr)
        return 2
    return run


def run(args: argparse.Namespace) -> int:
    return int(args._recipe_run(args) or 0)
