"""Labelled corpus motions from the public G1 motion formats. The readers themselves live
beside the robot model (:mod:`rbfm_sdk.motion_files`: the runtime's ``--reference`` needs
them without the training package); their names stay importable from here."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rbfm_sdk.errors import MotionFileError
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
    read_motion,
    read_motion_frames,
    resample,
    sdk_to_isaac,
)
from rbfm_sdk.training.corpus import Motion, single_label

if TYPE_CHECKING:
    from rbfm_sdk.config import RobotConfig

__all__ = ["ISAAC_TO_SDK", "READERS", "SUFFIXES", "MotionFileError", "MotionImportError",
           "anchor_to_origin", "import_motion", "isaac_to_sdk", "label_from_name",
           "read_beyondmimic_npz", "read_gmr_pickle", "read_lafan_csv", "read_motion",
           "read_motion_frames", "resample", "sdk_to_isaac"]


def label_from_name(stem: str) -> str:
    """``walk1_subject5`` → ``walk``: LAFAN1-style names without take/subject numbers."""
    words = [w for w in re.split(r"[_\-\s]+", stem) if w and not w.startswith("subject")]
    words = [re.sub(r"\d+$", "", w) for w in words]
    return " ".join(w for w in words if w) or stem


def import_motion(path: Path | str, *, fmt: str | None = None,
                  texts: Sequence[str] | None = None, action: str | None = None,
                  anchor: bool = True, fps: float | None = None, quat_order: str | None = None,
                  robot: RobotConfig | None = None) -> Motion:
    """Read one file (format from ``fmt`` or the suffix) into a 50 fps labelled Motion,
    checked for plausibility (:func:`rbfm_sdk.motion_files.read_motion`; ``fps`` and
    ``quat_order`` state what the file does not, or override it)."""
    path = Path(path)
    read = read_motion(path, fmt=fmt, fps=fps, quat_order=quat_order, robot=robot)
    frames = resample(read.frames, read.source.fps)
    if anchor:
        frames = anchor_to_origin(frames)
    label = label_from_name(path.stem)
    return single_label(path.stem, frames.astype(np.float32), action or label.replace(" ", "_"),
                        tuple(texts) if texts else (label,), source=read.fmt)
