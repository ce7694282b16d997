"""Tracking quality in the emulator: success / fall rate / root-relative MPJPE, with and
without 100 N / 0.1 s pushes, for a tracker against baselines measured in the same run:
plain PD passthrough of the reference, the privileged teacher the demo tracker is
distilled from (:mod:`rbfm_sdk.training.tracker_bc`) and holosoma's RL locomotion expert
following the reference's root twist (:mod:`rbfm_sdk.policies`).

    python benchmarks/bench_tracker.py --corpus DIR [--bundle DIR] [--split test]

Failure definition (paper appendix): pelvis ≤ 0.3 m, any frame MPJPE ≥ 100 mm, xy drift ≥ 3 m.
"""

from __future__ import annotations

import argparse
import json
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", required=True)
    parser.add_argument("--bundle", default=None, help="default: the shipped demo bundle")
    parser.add_argument("--split", default="test", help="train, val, test or all")
    parser.add_argument("--max-motions", type=int, default=0, help="0: all of the split")
    parser.add_argument("--out", default=None, help="write the table as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from pathlib import Path

    import rbfm_sdk
    from rbfm_sdk.bundle import load_bundle
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.policies import PolicyTracker
    from rbfm_sdk.training.corpus import load_corpus
    from rbfm_sdk.training.tracker_cli import references
    from rbfm_sdk.training.tracker_eval import PassthroughTracker, TeacherTracker, evaluate

    robot = load_robot_config()
    corpus = load_corpus(args.corpus)
    split = None if args.split == "all" else args.split
    subsets = {kind: references(corpus, split, kind)[: args.max_motions or None]
               for kind in ("stationary", "locomotion")}
    demo = Path(rbfm_sdk.__file__).parent / "bundles" / "demo"
    _, tracker, _ = load_bundle(args.bundle or demo, robot)
    candidates = {
        "PD passthrough (baseline)": PassthroughTracker(robot),
        "privileged teacher (baseline)": lambda backend: TeacherTracker(robot, backend),
        # holosoma's RL walking policy, following the reference's root twist (its arms stay
        # at its default pose: the MPJPE criterion fails it on arm-heavy motions)
        "loco expert (baseline)": PolicyTracker.load("holosoma-loco", robot),
        "bundle tracker": tracker,
    }
    for kind, refs in subsets.items():
        print(f"{kind}: {len(refs)} {args.split} motions ({sum(map(len, refs)) / 50:.0f} s)")
    print(f"{'tracker':<32}{'motions':>11}{'pushes':>7}{'success':>9}{'falls':>7}"
          f"{'MPJPE mm':>10}{'fail: fall/mpjpe/drift':>24}{'wall s':>8}")
    table = []
    for name, tr in candidates.items():
        for kind, refs in subsets.items():
            for pushes in (False, True):
                t0 = time.monotonic()
                r = evaluate(robot, tr, refs, pushes=pushes, seed=1)
                f = r["failures"]
                print(f"{name:<32}{kind:>11}{'yes' if pushes else 'no':>7}"
                      f"{r['success_rate']:>9.0%}{r['fall_rate']:>7.0%}{r['mpjpe_mm']:>10.1f}"
                      f"{f['fall']:>12}/{f['mpjpe']}/{f['drift']:<9}"
                      f"{time.monotonic() - t0:>8.0f}")
                table.append({"tracker": name, "motions": kind, "pushes": pushes, **r})
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(table, fh, indent=1)


if __name__ == "__main__":
    main()
