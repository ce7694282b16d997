"""Labelled corpus motions from the public G1 motion formats. The readers themselves live
beside the robot model (:mod:`rbfm_sdk.motion_files`: the runtime's ``--reference`` needs
them without the training package); their names stay importable from here."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rbfm_sdk.motion_files import (  # the readers, re-exported for training code and users
    ISAAC_TO_SDK,
    READERS,
    SUFFIXES,
    MotionImportError,
    anchor_to_origin,
    isaac_to_sdk,
    read_beyondmimic_npz,
    read_gmr_pickle,
    read_lafan_csv,
    read_motion_frames,
    resample,
    sdk_to_isaac,
)
from rbfm_sdk.training.corpus import Motion, single_label

__all__ = ["ISAAC_TO_SDK", "READERS", "SUFFIXES", "MotionImportError", "anchor_to_origin",
           "import_motion", "isaac_to_sdk", "label_from_name", "read_beyondmimic_npz",
           "read_gmr_pickle", "read_lafan_csv", "read_motion_frames", "resample",
           "sdk_to_isaac"]


def label_from_name(stem: str) -> str:
    """``walk1_subject5`` → ``walk``: LAFAN1-style names without take/subject numbers."""
    words = [w for w in re.split(r"[_\-\s]+", stem) if w and not w.startswith("subject")]
    words = [re.sub(r"\d+$", "", w) for w in words]
    return " ".join(w for w in words if w) or stem


def import_motion(path: Path | str, *, fmt: str | None = None,
                  texts: Sequence[str] | None = None, action: str | None = None,
                  anchor: bool = True) -> Motion:
    """Read one file (format from ``fmt`` or the suffix) into a 50 fps labelled Motion."""
    path = Path(path)
    fmt = fmt or SUFFIXES.get(path.suffix.lower())
    if fmt not in READERS:
        raise MotionImportError(f"{path.name}: unknown format {fmt!r}; known: {sorted(READERS)}")
    frames, fps = READERS[fmt](path)
    frames = resample(frames, fps)
    if anchor:
        frames = anchor_to_origin(frames)
    label = label_from_name(path.stem)
    return single_label(path.stem, frames.astype(np.float32), action or label.replace(" ", "_"),
                        tuple(texts) if texts else (label,), source=fmt)
