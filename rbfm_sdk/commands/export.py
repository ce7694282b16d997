"""``rbfm-sdk export``: planner + tracker checkpoints → a checked model bundle."""

from __future__ import annotations

import argparse

HELP = "checkpoints (or fresh weights) -> a checked model bundle (TorchScript + manifest.json)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", metavar="CKPT",
                        help="planner checkpoint (.pt), or a bundle to take the planner from")
    parser.add_argument("--tracker", metavar="CKPT",
                        help="tracker checkpoint (.pt), or a bundle to take the tracker from")
    parser.add_argument("--random-init", action="store_true",
                        help="use freshly initialised weights for any model without a "
                             "checkpoint (smoke use only: the motions are meaningless)")
    parser.add_argument("--size", choices=("demo", "paper"), default="demo",
                        help="model size for --random-init (default: demo)")
    parser.add_argument("--seed", type=int, default=0, help="seed for --random-init weights")
    parser.add_argument("--out", required=True, metavar="DIR", help="bundle directory to write")
    parser.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path")
    parser.add_argument("--format", dest="formats", action="append", metavar="ENGINE",
                        help="model format(s) to write (repeatable; default: torchscript)")
    parser.add_argument("--force", action="store_true", help="replace an existing --out")
    parser.add_argument("--locomotion-expert", default=None, metavar="POLICY",
                        help="an RL policy spec (e.g. holosoma-loco) that takes over from the "
                             "tracker while the reference walks (rbfm_sdk.policies.blend)")
    parser.add_argument("--texts", metavar="FILE", default=None,
                        help="more commands to precompute embeddings for (one per line); the "
                             "planner's training texts (its run directory's "
                             "text_embeddings.npz, or the --planner bundle's) always are")


def planner_texts(planner: str | None, extra: str | None) -> tuple[str, ...]:
    """The texts whose embeddings the bundle ships: those the planner was trained on (the
    ``text_embeddings.npz`` its training run wrote beside the checkpoint, or the table of a
    bundle it comes from) and the lines of ``extra``."""
    from pathlib import Path

    import numpy as np

    texts: list[str] = []
    if planner:
        p = Path(planner)
        table = p / "text_embeddings.npz" if p.is_dir() else p.parent / "text_embeddings.npz"
        if table.is_file():
            with np.load(table, allow_pickle=False) as z:
                texts += [str(t) for t in z["texts"]]
    if extra:
        texts += [line.strip() for line in Path(extra).read_text().splitlines()]
    return tuple(t for t in texts if t)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import BundleError
    from rbfm_sdk.exporters.bundle_writer import export_bundle
    from rbfm_sdk.models.checkpoint import (
        load_planner_checkpoint,
        load_tracker_checkpoint,
        tracker_gains,
    )
    from rbfm_sdk.models.planner import PlannerConfig, build_planner
    from rbfm_sdk.models.tracker import TrackerConfig, build_tracker

    if not args.random_init and not (args.planner and args.tracker):
        raise BundleError("export needs --planner and --tracker checkpoints, or --random-init")
    robot = load_robot_config(args.robot)
    torch.manual_seed(args.seed)
    if args.planner:
        planner_cfg, planner = load_planner_checkpoint(args.planner)
    else:
        planner_cfg = getattr(PlannerConfig, args.size)()
        planner = build_planner(planner_cfg)
    gains = None
    if args.tracker:
        tracker_cfg, tracker = load_tracker_checkpoint(args.tracker)
        gains = tracker_gains(args.tracker)
    else:
        tracker_cfg = getattr(TrackerConfig, args.size)()
        tracker = build_tracker(tracker_cfg)
    result = export_bundle(
        planner=planner, planner_cfg=planner_cfg, tracker=tracker, tracker_cfg=tracker_cfg,
        robot=robot, out_dir=args.out, formats=tuple(args.formats or ("torchscript",)),
        overwrite=args.force, kp_nm_per_rad=None if gains is None else np.asarray(gains[0]),
        kd_nm_s_per_rad=None if gains is None else np.asarray(gains[1]),
        locomotion_expert=args.locomotion_expert, texts=planner_texts(args.planner, args.texts),
    )
    print(f"wrote {result.path}")
    for name, entry in result.manifest["files"].items():
        print(f"  {name:<20} {entry['bytes'] / 1e6:8.2f} MB  sha256 {entry['sha256'][:16]}")
    for key, err in result.parity.items():
        print(f"  parity {key:<26} max relative error {err:.2e} (tolerance "
              f"{result.manifest['parity']['tolerance']:.0e})")
    random = [k for k in ("planner", "tracker") if not getattr(args, k)]
    if random:
        print(f"  note: random-init {' and '.join(random)} ({args.size} size, seed "
              f"{args.seed}): smoke use only")
    return 0
