"""``rbfm-sdk train corpus``: generate the synthetic corpus or import G1 motion files,
curate them physically and write a corpus directory with its dataset card."""

from __future__ import annotations

import argparse
import json
import sys
import time

HELP = ("build a motion corpus (synthetic, recorded under an RL expert in the emulator, or "
        "imported LAFAN1 CSV / GMR pkl / npz)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="corpus directory to write")
    p.add_argument("--hours", type=float, default=0.75,
                   help="synthetic motion to generate before curation (default 0.75)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--import", dest="files", nargs="+", metavar="FILE",
                   help="import these files instead of generating (format from the suffix)")
    p.add_argument("--format", choices=("lafan_csv", "gmr_pkl", "beyondmimic_npz"),
                   help="force the import format")
    p.add_argument("--fps", type=float, default=None, metavar="N",
                   help="with --import: the files' frame rate, overriding the file and the "
                        "format's convention (LAFAN1 CSV: 30; GMR pkl and BeyondMimic npz "
                        "carry theirs); a sidecar FILE.json {\"fps\": N} states it per file")
    p.add_argument("--quat-order", choices=("wxyz", "xyzw"), default=None,
                   help="with --import: the order of the root quaternion's components in "
                        "the files (default: the format's, xyzw for LAFAN1 CSV and GMR pkl, "
                        "wxyz for npz); a sidecar FILE.json {\"quat_order\": ...} per file")
    p.add_argument("--text", action="append", help="label text for imported files "
                   "(repeatable paraphrases; default: from the file name)")
    p.add_argument("--expert", default=None, metavar="POLICY",
                   help="record a dynamically verified locomotion corpus under this RL policy "
                        "(e.g. holosoma-loco) in the emulator instead of generating kinematic "
                        "motion (--hours of kept clips)")
    p.add_argument("--target-fraction", type=float, default=None, metavar="F",
                   help="with --expert: the share of clips that walk to a target (most of "
                        "them then reach it with a hand); default 0.3")
    p.add_argument("--moving-fraction", type=float, default=None, metavar="F",
                   help="with --expert: the share of the target clips whose target moves "
                        "(the robot follows it and reaches it while walking); default 0")
    p.add_argument("--follow-lead-s", type=float, default=None, metavar="S",
                   help="with --expert: label a moving target where it will be S seconds "
                        "later at its velocity then (export the planner trained on it with "
                        "the same target_lead_s); default 0")
    p.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path")
    p.add_argument("--verify", action="store_true",
                   help="execute every clip of --motions DIR under a tracker in the emulator "
                        "and keep the measured 50 Hz frames of those that neither fall, "
                        "drift >= 3 m, exceed 100 mm root-relative MPJPE in a frame nor "
                        "fault; a card says why each dropped one was dropped")
    p.add_argument("--motions", default=None, metavar="DIR",
                   help="with --verify: the directory of motion files (every format the "
                        "importers read, searched recursively)")
    p.add_argument("--tracker", default="bundle", metavar="NAME",
                   help="with --verify: bundle (the bundle's tracker, default), pd, or a spec "
                        "policy (e.g. twist2, or a YAML path) with --tracker-model")
    p.add_argument("--tracker-model", default=None, metavar="PATH",
                   help="with --verify: your copy of the spec policy's model file")
    p.add_argument("--bundle", default=None, metavar="DIR",
                   help="with --verify: the bundle whose tracker runs (default: the demo)")
    p.add_argument("--held-out", type=float, default=0.1, metavar="F",
                   help="with --verify: the share of kept clips held out as the test split "
                        "(by a hash of the name; default 0.1)")


def _expert_overrides(args: argparse.Namespace) -> dict:
    out = {}
    for name in ("target_fraction", "moving_fraction"):
        value = getattr(args, name)
        if value is None:
            continue
        if not 0.0 <= value <= 1.0:
            flag = "--" + name.replace("_", "-")
            raise SystemExit(f"rbfm-sdk train corpus: {flag} {value} is outside [0, 1]")
        out[name] = value
    if args.follow_lead_s is not None:
        if not 0.0 <= args.follow_lead_s <= 3.0:
            raise SystemExit(f"rbfm-sdk train corpus: --follow-lead-s {args.follow_lead_s} "
                             f"is outside [0, 3] s")
        out["follow_lead_s"] = args.follow_lead_s
    return out


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.errors import ConfigError

    if args.verify:
        return _verify(args)
    if args.motions is not None:
        raise ConfigError("--motions DIR is read by --verify: give both")
    if not args.files and (args.fps is not None or args.quat_order is not None):
        raise ConfigError("--fps and --quat-order describe the --import files: give them "
                          "with --import FILE ...")

    robot = load_robot_config(args.robot)
    t0 = time.monotonic()
    if args.files:
        card = _import(args, robot)
    elif args.expert:
        from rbfm_sdk.training.expert_corpus import ExpertCorpusConfig, build_expert_corpus

        card = build_expert_corpus(robot, args.out, hours=args.hours,
                                   cfg=ExpertCorpusConfig(policy=args.expert, seed=args.seed,
                                                          **_expert_overrides(args)),
                                   progress=_progress)
        if sys.stdout.isatty():
            print()
    else:
        from rbfm_sdk.training.synthetic import build_corpus

        card = build_corpus(robot, args.out, hours=args.hours, seed=args.seed,
                            progress=_progress)
        if sys.stdout.isatty():
            print()
    cur = card["curation"]
    print(f"wrote {args.out}: {card['motions']} motions, {card['hours']:.3f} h, "
          f"{len(card['actions'])} actions, {card['distinct_texts']} texts "
          f"({time.monotonic() - t0:.0f} s)")
    print("curation:", json.dumps({k: cur[k] for k in ("checked", "kept", "rejected",
                                                         "repaired", "generation_failed",
                                                         "clips", "discarded_fell_or_missed")
                                    if k in cur}))
    return 0


def _progress(stage: str, done: int, total: int) -> None:
    if sys.stdout.isatty():
        print(f"\r{stage}: {done}/{total}", end="", flush=True)


def _import(args: argparse.Namespace, robot) -> dict:  # noqa: ANN001
    from rbfm_sdk.training.corpus import write_corpus
    from rbfm_sdk.training.curation import Curator, curation_report
    from rbfm_sdk.training.importers import import_motion

    curator = Curator(robot)
    motions = [import_motion(f, fmt=args.format, texts=args.text, fps=args.fps,
                             quat_order=args.quat_order, robot=robot)
               for f in args.files]  # every file read and checked before anything is written
    results = [curator.curate(m) for m in motions]
    kept = [r.motion for r in results if r.motion is not None]
    return write_corpus(kept, args.out, name="imported", curation=curation_report(results))


def _verify(args: argparse.Namespace) -> int:
    """``--verify``: :func:`rbfm_sdk.training.verify.verify_corpus` with its flags checked."""
    from rbfm_sdk.bench.tracking import parse_trackers
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.runner import resolve_bundle
    from rbfm_sdk.training.verify import verify_corpus

    if not args.motions:
        raise ConfigError("--verify needs --motions DIR (a directory of motion files)")
    if args.files or args.expert:
        raise ConfigError("--verify reads --motions DIR; --import and --expert are other "
                          "sources")
    if "," in args.tracker:
        raise ConfigError(f"--tracker {args.tracker!r}: one tracker (bundle, pd or a spec)")
    t0 = time.monotonic()
    (tracker,) = parse_trackers(args.tracker, args.tracker_model)
    bundle = resolve_bundle(args.bundle, engine="torchscript", preload_text=False)
    card = verify_corpus(args.motions, args.out, tracker=tracker, bundle=bundle,
                         held_out=args.held_out, fps=args.fps, quat_order=args.quat_order,
                         log=lambda m: print(m, flush=True))
    cur = card["curation"]
    print(f"wrote {args.out}: {cur['kept']} of {cur['checked']} clips kept "
          f"({cur['kept_s']:.1f} s; train {cur['splits']['train']}, test "
          f"{cur['splits']['test']}), {cur['dropped']} dropped, {cur['refused']} refused, "
          f"under {tracker.name} ({time.monotonic() - t0:.0f} s); card: "
          f"{args.out}/VERIFY.md")
    for name, why in cur["dropped_clips"].items():
        print(f"  dropped {name}: {why}")
    return 0
