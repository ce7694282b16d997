"""``rbfm-sdk train tracker``: the demo tracker by DAgger from the privileged walking teacher
(:mod:`rbfm_sdk.training.tracker_bc`) on a corpus' motions, resumable."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

HELP = "train the demo tracker in the emulator (DAgger from a privileged walking teacher)"

KINDS = ("all", "stationary", "locomotion")
LOCOMOTION_PREFIXES = ("walk", "turn")
TRAVEL_M = 0.15  # a motion whose root travels this far steps (a reach's approach walks)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--corpus", required=True, metavar="DIR", help="motion corpus directory")
    parser.add_argument("--out", required=True, metavar="DIR", help="checkpoint / curves folder")
    parser.add_argument("--split", default="train", help="corpus split to train on")
    parser.add_argument("--motions", choices=KINDS, default="all",
                        help="which motions of the split (stationary: the feet stay planted)")
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--episodes", type=int, default=24, help="rollouts per iteration")
    parser.add_argument("--episode-s", type=float, default=8.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument("--robot", default="g1_29dof")
    from rbfm_sdk.training.tracker_distill_cli import add_distill_arguments

    add_distill_arguments(parser)  # --teacher SPEC: tracker_distill


def references(corpus, split: str, kind: str = "all") -> list:
    """Motion frames ``(T, 36)`` of ``split``: ``all``, only ``stationary`` ones (feet stay
    planted) or only ``locomotion`` (a walk/turn segment, or the root travels ``TRAVEL_M``)."""
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r}: valid {', '.join(KINDS)}")
    out = []
    for i in corpus.indices(split):
        frames = corpus.motion_frames(int(i)).astype("float64")
        actions = [s.action for s in corpus.segments(int(i))]
        travel = float(np.linalg.norm(frames[:, :2] - frames[0, :2], axis=-1).max())
        steps = travel > TRAVEL_M or any(a.startswith(LOCOMOTION_PREFIXES) for a in actions)
        if kind == "all" or steps == (kind == "locomotion"):
            out.append(frames)
    return out


def run(args: argparse.Namespace) -> int:
    if args.teacher:  # distil a spec policy (rbfm_sdk.training.tracker_distill)
        from rbfm_sdk.training.tracker_distill_cli import run_distill

        return run_distill(args)
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.training.corpus import load_corpus
    from rbfm_sdk.training.tracker_bc import TrackerBCConfig, train_tracker

    robot = load_robot_config(args.robot)
    refs = references(load_corpus(args.corpus), args.split, args.motions)
    if not refs:
        raise ConfigError(f"{args.corpus}: no {args.split!r} motions to train the tracker on")
    print(f"{len(refs)} reference motions from {args.corpus} ({args.split})")
    cfg = TrackerBCConfig(iterations=args.iterations, episodes_per_iteration=args.episodes,
                          episode_s=args.episode_s, seed=args.seed)
    ckpt = train_tracker(robot, refs, Path(args.out), cfg=cfg, resume=not args.fresh)
    print(f"wrote {ckpt} (curves: {Path(args.out) / 'curve.png'})")
    return 0
