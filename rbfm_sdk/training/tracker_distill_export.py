"""A candidate bundle from a distilled tracker checkpoint: the base bundle's planner and text
table, the checkpoint's tracker, with or without the base's gait blend.

``rbfm-sdk export --planner BASE --tracker CKPT`` does the same but re-encodes every text of
the base's table with the text encoder (6.6 min on this machine while it trained); this
copies the base's ``text_embeddings.npz`` instead (the same texts, the same file) and records
it in the manifest as the export does.

    python -m rbfm_sdk.training.tracker_distill_export CKPT OUT [--base DIR] [--no-blend]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

DEMO = Path(__file__).resolve().parents[1] / "bundles" / "demo"
TEXT_TABLE = "text_embeddings.npz"


def export_candidate(ckpt: str | Path, out: str | Path, *, base: str | Path = DEMO,
                     blend: bool = True, formats: tuple[str, ...] = ("torchscript",)) -> Path:
    """Write the candidate bundle ``out`` (replaced if it exists); ``blend``: keep the base
    manifest's ``locomotion_expert`` (the gait blend), else the tracker runs alone."""
    import numpy as np

    from rbfm_sdk.bundle import sha256_file
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.exporters.bundle_writer import export_bundle
    from rbfm_sdk.models.checkpoint import (
        load_planner_checkpoint,
        load_tracker_checkpoint,
        tracker_gains,
    )

    base, out = Path(base), Path(out)
    manifest = json.loads((base / "manifest.json").read_text())
    robot = load_robot_config("g1_29dof")
    planner_cfg, planner = load_planner_checkpoint(base)
    tracker_cfg, tracker = load_tracker_checkpoint(ckpt)
    gains = tracker_gains(ckpt)
    expert = manifest.get("locomotion_expert", {}).get("policy") if blend else None
    export_bundle(planner=planner, planner_cfg=planner_cfg, tracker=tracker,
                  tracker_cfg=tracker_cfg, robot=robot, out_dir=out, formats=formats,
                  overwrite=True,
                  kp_nm_per_rad=None if gains is None else np.asarray(gains[0]),
                  kd_nm_s_per_rad=None if gains is None else np.asarray(gains[1]),
                  locomotion_expert=expert)
    table = base / TEXT_TABLE
    if table.is_file():
        shutil.copyfile(table, out / TEXT_TABLE)
        written = json.loads((out / "manifest.json").read_text())
        written["files"][TEXT_TABLE] = {"sha256": sha256_file(out / TEXT_TABLE),
                                        "bytes": (out / TEXT_TABLE).stat().st_size}
        written["text_encoder"]["embeddings"] = TEXT_TABLE
        (out / "manifest.json").write_text(json.dumps(written, indent=2) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt")
    p.add_argument("out")
    p.add_argument("--base", default=str(DEMO))
    p.add_argument("--no-blend", action="store_true", help="the tracker alone (no gait blend)")
    args = p.parse_args(argv)
    print(f"wrote {export_candidate(args.ckpt, args.out, base=args.base, blend=not args.no_blend)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
