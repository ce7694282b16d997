"""``rbfm-sdk train tracker --teacher SPEC``: the BFM distilled from a reference-driven spec
policy (TWIST2) by DAgger (:mod:`rbfm_sdk.training.tracker_distill`), resumable.

The motion mix: ``--teacher-motions DIR`` (e.g. TWIST2's example motions; every file the
importers read, minus the ``--holdout`` ones), the ``--corpus`` (synthetic) and any
``--expert-corpus`` directories, drawn with the ``--*-weight`` shares."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_HOLDOUT = ("walk_003", "Swing")
MOTION_SUFFIXES = (".pkl", ".csv", ".npz")


def add_distill_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("distillation from a spec policy (--teacher)")
    g.add_argument("--teacher", default=None, metavar="NAME|SPEC.yaml",
                   help="distil this reference-driven spec policy (e.g. twist2) instead of "
                        "the privileged walking teacher")
    g.add_argument("--teacher-model", default=None, metavar="PATH",
                   help="the teacher's model file (sha256 checked against its spec)")
    g.add_argument("--teacher-motions", default=None, metavar="DIR",
                   help="motion files to track (e.g. TWIST2's example motions)")
    g.add_argument("--holdout", action="append", default=None, metavar="SUBSTRING",
                   help="leave out --teacher-motions files whose name contains this "
                        f"(repeatable; default: {', '.join(DEFAULT_HOLDOUT)})")
    g.add_argument("--expert-corpus", action="append", default=[], metavar="DIR",
                   help="an expert-recorded corpus to add (repeatable)")
    g.add_argument("--teacher-weight", type=float, default=2.0,
                   help="relative share of episodes on --teacher-motions (default 2)")
    g.add_argument("--corpus-weight", type=float, default=1.0, help="... on --corpus (1)")
    g.add_argument("--expert-weight", type=float, default=1.0,
                   help="... on the --expert-corpus motions (1)")
    g.add_argument("--init", default="demo", metavar="BUNDLE|CKPT",
                   help="tracker to fine-tune (default: the shipped demo bundle's; 'none': "
                        "fresh weights)")
    g.add_argument("--feedforward", choices=("none", "inverse_dynamics", "keep"),
                   default="none", help="the student's feed-forward (default none: the "
                   "inverse dynamics of retargeted human motion reaches 10 rad on the ankles)")
    g.add_argument("--beta-decay", type=int, default=10,
                   help="iterations over which the teacher's share decays to 0")


def teacher_motion_files(directory: str | Path, holdout: tuple[str, ...]) -> tuple[list, list]:
    """``(train, held out)`` motion files of ``directory``; a holdout matching no file is a
    :class:`ConfigError`."""
    from rbfm_sdk.errors import ConfigError

    d = Path(directory)
    if not d.is_dir():
        raise ConfigError(f"--teacher-motions {d}: not a directory")
    files = sorted(p for p in d.iterdir() if p.suffix in MOTION_SUFFIXES)
    for h in holdout:
        if not any(h in p.name for p in files):
            raise ConfigError(f"--holdout {h!r}: no file of {d} contains it "
                              f"({len(files)} motion files)")
    held = [p for p in files if any(h in p.name for h in holdout)]
    return [p for p in files if p not in held], held


def run_distill(args: argparse.Namespace) -> int:
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.reference import load_reference
    from rbfm_sdk.training.corpus import load_corpus
    from rbfm_sdk.training.tracker_cli import references
    from rbfm_sdk.training.tracker_distill import (
        DEFAULT_INIT,
        DistillConfig,
        MotionSource,
        TeacherPolicy,
        train_distill,
    )

    robot = load_robot_config(args.robot)
    sources = []
    if args.teacher_motions:
        train, held = teacher_motion_files(args.teacher_motions,
                                           tuple(args.holdout or DEFAULT_HOLDOUT))
        print(f"{len(train)} teacher motions, held out: {', '.join(p.name for p in held)}")
        sources.append(MotionSource("teacher_motions", [load_reference(p) for p in train],
                                    args.teacher_weight))
    refs = references(load_corpus(args.corpus), args.split, args.motions)
    if refs:
        sources.append(MotionSource("corpus", refs, args.corpus_weight))
    expert = [r for d in args.expert_corpus for r in references(load_corpus(d), args.split)]
    if expert:
        sources.append(MotionSource("expert", expert, args.expert_weight))
    if not sources:
        raise ConfigError("--teacher: no motions to train on (--teacher-motions, --corpus, "
                          "--expert-corpus)")
    for s in sources:
        print(f"  {s.name}: {len(s.motions)} motions, weight {s.weight:g}")
    cfg = DistillConfig(iterations=args.iterations, episodes_per_iteration=args.episodes,
                        episode_s=args.episode_s, seed=args.seed,
                        beta_decay_iterations=args.beta_decay)
    teacher = TeacherPolicy.load(robot, args.teacher, args.teacher_model)
    init = {"none": None, "demo": DEFAULT_INIT}.get(args.init, args.init)
    ckpt = train_distill(robot, sources, teacher, Path(args.out), cfg=cfg, init=init,
                         resume=not args.fresh,
                         feedforward=None if args.feedforward == "keep" else args.feedforward)
    print(f"wrote {ckpt} (curve: {Path(args.out) / 'curve.csv'})")
    return 0
