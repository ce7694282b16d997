"""The motion corpus on disk: 50 fps 36-dim G1 motions with text segments and targets.

Layout of a corpus directory::

    index.json          # schema, fps, shard list, one record per motion (see MotionRecord)
    card.json / CARD.md # dataset card: counts, hours per split and per action, curation report
    shard_000.npz       # frames (N, 36) float32 of the shard's motions back to back,
                        # offsets (M + 1,) int64 into frames

Frames are ``[root_pos_w (3), root_quat_w wxyz (4), q (29, SDK order)]``, world z up
(:mod:`rbfm_sdk.motion`). Each motion carries one or more :class:`Segment` s: a frame range,
a canonical action name (for evaluation), paraphrased texts (any of which may be used as
the condition) and an optional target position ``(3,)`` in the world frame.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import RbfmError
from rbfm_sdk.motion import FPS, FRAME_DIM

if TYPE_CHECKING:
    from rbfm_sdk.config import RobotConfig

SCHEMA = "rbfm-corpus/1"
SPLITS = ("train", "val", "test")
DEFAULT_SPLIT_FRACTIONS = (0.9, 0.05, 0.05)
FRAMES_PER_SHARD = 500_000


class CorpusError(RbfmError, ValueError):
    """A corpus directory or motion is malformed."""


@dataclass(frozen=True, kw_only=True)
class Segment:
    """A labelled frame range ``[start, end)`` of one motion."""

    start: int
    end: int
    action: str  # canonical label, e.g. "walk_forward"
    texts: tuple[str, ...]  # paraphrases; the first is the canonical text
    target_w: tuple[float, float, float] | None = None  # world frame, m

    def to_json(self) -> dict[str, Any]:
        return {
            "start": self.start,
            "end": self.end,
            "action": self.action,
            "texts": list(self.texts),
            "target_w": None if self.target_w is None else [float(v) for v in self.target_w],
        }

    @staticmethod
    def from_json(raw: dict[str, Any]) -> Segment:
        target = raw.get("target_w")
        return Segment(
            start=int(raw["start"]),
            end=int(raw["end"]),
            action=str(raw["action"]),
            texts=tuple(raw["texts"]),
            target_w=None if target is None else tuple(float(v) for v in target),  # type: ignore[arg-type]
        )


@dataclass(frozen=True, kw_only=True)
class Motion:
    """One motion: ``frames`` (T, 36) float32 at 50 fps, world frame, quat wxyz."""

    name: str
    frames: np.ndarray
    segments: tuple[Segment, ...]
    source: str = "unknown"
    split: str | None = None  # None: assigned from the name's hash when written

    def __post_init__(self) -> None:
        validate_frames(self.frames, self.name)
        t = self.frames.shape[0]
        if not self.segments:
            raise CorpusError(f"motion {self.name!r}: at least one segment is required")
        for s in self.segments:
            if not 0 <= s.start < s.end <= t:
                raise CorpusError(
                    f"motion {self.name!r}: segment {s.action!r} [{s.start}, {s.end}) "
                    f"outside [0, {t}]"
                )
            if not s.texts:
                raise CorpusError(f"motion {self.name!r}: segment {s.action!r} has no text")
        if self.split is not None and self.split not in SPLITS:
            raise CorpusError(f"motion {self.name!r}: split {self.split!r} not in {SPLITS}")

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])


def validate_frames(frames: np.ndarray, name: str) -> None:
    """Shape (T, 36), finite, unit quaternions (to 1e-3)."""
    if frames.ndim != 2 or frames.shape[1] != FRAME_DIM:
        raise CorpusError(f"motion {name!r}: frames shape {frames.shape}, expected (T, 36)")
    if not np.all(np.isfinite(frames)):
        raise CorpusError(f"motion {name!r}: frames contain NaN or inf")
    norms = np.linalg.norm(frames[:, 3:7], axis=-1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
    if bad.size:
        raise CorpusError(
            f"motion {name!r}: root quaternion not unit at frame {bad[0]} "
            f"(|q| = {norms[bad[0]]:.4f})"
        )


def single_label(name: str, frames: np.ndarray, action: str, texts: Sequence[str],
                 source: str, target_w: Sequence[float] | None = None) -> Motion:
    """A motion labelled as a whole."""
    seg = Segment(start=0, end=int(frames.shape[0]), action=action, texts=tuple(texts),
                  target_w=None if target_w is None else tuple(map(float, target_w)))  # type: ignore[arg-type]
    return Motion(name=name, frames=np.asarray(frames, np.float32), segments=(seg,), source=source)


def hash_split(name: str, fractions: Sequence[float] = DEFAULT_SPLIT_FRACTIONS) -> str:
    """Deterministic split from the name (stable across runs and machines)."""
    u = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little") / 2.0**64
    edges = np.cumsum(fractions)
    return SPLITS[int(np.searchsorted(edges, u, side="right").clip(0, len(SPLITS) - 1))]


def canonicalize_quats(frames: np.ndarray) -> np.ndarray:
    """Copy with root quaternions sign-continuous along time and the first one w >= 0."""
    out = np.array(frames, dtype=np.float32, copy=True)
    q = out[:, 3:7]
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.concatenate([[q[0, 0] < 0], dots < 0])
    sign = np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0).astype(np.float32)
    out[:, 3:7] = q * sign[:, None]
    return out


# --------------------------------------------------------------------------- writing


def write_corpus(motions: Iterable[Motion], out_dir: Path | str, *, name: str,
                 curation: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write motions as shards + index + dataset card; returns the card."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    records: list[dict[str, Any]] = []
    shards: list[str] = []
    buf: list[np.ndarray] = []
    buf_frames = 0

    def flush() -> None:
        nonlocal buf, buf_frames
        if not buf:
            return
        fname = f"shard_{len(shards):03d}.npz"
        offsets = np.concatenate([[0], np.cumsum([b.shape[0] for b in buf])]).astype(np.int64)
        np.savez(out / fname, frames=np.concatenate(buf).astype(np.float32), offsets=offsets)
        shards.append(fname)
        buf, buf_frames = [], 0

    seen: set[str] = set()
    for m in motions:
        if m.name in seen:
            raise CorpusError(f"motion name {m.name!r} is used twice")
        seen.add(m.name)
        records.append({
            "name": m.name,
            "shard": len(shards),
            "slot": len(buf),
            "n_frames": m.n_frames,
            "split": m.split or hash_split(m.name),
            "source": m.source,
            "segments": [s.to_json() for s in m.segments],
        })
        buf.append(canonicalize_quats(m.frames))
        buf_frames += m.n_frames
        if buf_frames >= FRAMES_PER_SHARD:
            flush()
    flush()
    index = {"schema": SCHEMA, "name": name, "fps": FPS, "frame_dim": FRAME_DIM,
             "shards": shards, "motions": records}
    (out / "index.json").write_text(json.dumps(index, indent=1))
    card = dataset_card(records, name=name, curation=curation)
    (out / "card.json").write_text(json.dumps(card, indent=1))
    (out / "CARD.md").write_text(card_markdown(card))
    return card


def dataset_card(records: list[dict[str, Any]], *, name: str,
                 curation: dict[str, Any] | None = None) -> dict[str, Any]:
    """Counts and hours per split, per action and per source."""
    def hours(n: int) -> float:
        return round(n / FPS / 3600.0, 4)

    splits: dict[str, dict[str, Any]] = {s: {"motions": 0, "frames": 0} for s in SPLITS}
    actions: dict[str, dict[str, Any]] = {}
    sources: dict[str, int] = {}
    texts: set[str] = set()
    n_target = 0
    for r in records:
        splits[r["split"]]["motions"] += 1
        splits[r["split"]]["frames"] += r["n_frames"]
        sources[r["source"]] = sources.get(r["source"], 0) + 1
        for s in r["segments"]:
            a = actions.setdefault(s["action"], {"segments": 0, "frames": 0})
            a["segments"] += 1
            a["frames"] += s["end"] - s["start"]
            texts.update(s["texts"])
            n_target += s["target_w"] is not None
    total = sum(v["frames"] for v in splits.values())
    for v in list(splits.values()) + list(actions.values()):
        v["hours"] = hours(v["frames"])
    return {
        "name": name, "schema": SCHEMA, "fps": FPS,
        "motions": len(records), "frames": total, "hours": hours(total),
        "splits": splits, "actions": dict(sorted(actions.items())), "sources": sources,
        "segments_with_target": n_target, "distinct_texts": len(texts),
        "curation": curation or {},
    }


def card_markdown(card: dict[str, Any]) -> str:
    lines = [f"# Dataset card: {card['name']}", "",
             f"{card['motions']} motions, {card['frames']} frames, {card['hours']:.3f} h at "
             f"{card['fps']} fps; {card['distinct_texts']} distinct texts; "
             f"{card['segments_with_target']} segments with a target.", "",
             "| split | motions | frames | hours |", "|---|---|---|---|"]
    for s, v in card["splits"].items():
        lines.append(f"| {s} | {v['motions']} | {v['frames']} | {v['hours']:.3f} |")
    lines += ["", "| action | segments | frames | hours |", "|---|---|---|---|"]
    for a, v in card["actions"].items():
        lines.append(f"| {a} | {v['segments']} | {v['frames']} | {v['hours']:.3f} |")
    if card["curation"]:
        lines += ["", "## Curation", "", "```", json.dumps(card["curation"], indent=1), "```"]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True, kw_only=True)
class Corpus:
    """A corpus loaded in memory: all frames back to back plus per-motion records."""

    root: Path
    name: str
    frames: np.ndarray  # (N, 36) float32
    starts: np.ndarray  # (M,) int64 start of each motion in ``frames``
    records: tuple[dict[str, Any], ...]
    card: dict[str, Any] = field(default_factory=dict)
    part: np.ndarray | None = None  # (M,) int64: which merged directory each motion came from

    @property
    def n_parts(self) -> int:
        return 1 if self.part is None else int(self.part.max(initial=0)) + 1

    def motion_frames(self, i: int) -> np.ndarray:
        s = int(self.starts[i])
        return self.frames[s:s + self.records[i]["n_frames"]]

    def segments(self, i: int) -> tuple[Segment, ...]:
        return tuple(Segment.from_json(s) for s in self.records[i]["segments"])

    def indices(self, split: str | None) -> np.ndarray:
        """Motion indices of ``split`` (all when None)."""
        if split is not None and split not in SPLITS:
            raise CorpusError(f"split {split!r} not in {SPLITS}")
        return np.array([i for i, r in enumerate(self.records)
                         if split is None or r["split"] == split], dtype=np.int64)

    def actions(self) -> list[str]:
        return sorted({s["action"] for r in self.records for s in r["segments"]})

    def motion(self, i: int) -> Motion:
        r = self.records[i]
        return Motion(name=r["name"], frames=np.array(self.motion_frames(i)),
                      segments=self.segments(i), source=r["source"], split=r["split"])


def load_corpus(root: Path | str | Sequence[Path | str], *,
                robot: RobotConfig | None = None) -> Corpus:
    """Load ``index.json`` and every shard of a corpus directory; several directories are
    merged in the order given (:func:`merge_corpora`). Every motion is checked for
    plausibility against ``robot`` (default ``g1_29dof``; :func:`check_corpus_motion`)."""
    if not isinstance(root, (str, Path)):
        return merge_corpora([load_corpus(r, robot=robot) for r in root])
    root = Path(root)
    try:
        index = json.loads((root / "index.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CorpusError(f"{root}: cannot read index.json: {exc}") from exc
    if index.get("schema") != SCHEMA:
        raise CorpusError(f"{root}/index.json: schema {index.get('schema')!r}, expected {SCHEMA}")
    if index.get("fps") != FPS or index.get("frame_dim") != FRAME_DIM:
        raise CorpusError(f"{root}/index.json: fps/frame_dim must be {FPS}/{FRAME_DIM}")
    shard_frames, shard_offsets = [], []
    for fname in index["shards"]:
        frames_k, offsets_k = _read_shard(root / fname)
        shard_frames.append(frames_k)
        shard_offsets.append(offsets_k)
    base = np.concatenate([[0], np.cumsum([f.shape[0] for f in shard_frames])]).astype(np.int64)
    frames = (np.concatenate(shard_frames) if shard_frames
              else np.zeros((0, FRAME_DIM), np.float32))
    starts = []
    for r in index["motions"]:
        off = shard_offsets[r["shard"]]
        s, e = int(off[r["slot"]]), int(off[r["slot"] + 1])
        if e - s != r["n_frames"]:
            raise CorpusError(f"{root}: motion {r['name']!r} has {e - s} frames in its shard, "
                              f"index says {r['n_frames']}")
        starts.append(base[r["shard"]] + s)
        check_corpus_motion(frames[starts[-1]:starts[-1] + e - s],
                            f"{root.name}/{index['shards'][r['shard']]} motion {r['name']!r}",
                            robot)
    card_path = root / "card.json"
    card = json.loads(card_path.read_text()) if card_path.exists() else {}
    return Corpus(root=root, name=index["name"], frames=frames,
                  starts=np.array(starts, dtype=np.int64), records=tuple(index["motions"]),
                  card=card)


def _read_shard(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``frames`` (N, 36) float32 and ``offsets`` of one shard (no unpickling)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            frames, offsets = z["frames"], z["offsets"]
    except Exception as exc:  # noqa: BLE001 - missing, corrupt, pickled or keyless shards
        raise CorpusError(f"{path}: cannot read the shard: {type(exc).__name__}: {exc}") from None
    if frames.ndim != 2 or frames.shape[1] != FRAME_DIM or frames.dtype.kind != "f":
        raise CorpusError(f"{path}: frames has shape {frames.shape} and dtype {frames.dtype}, "
                          f"expected (N, {FRAME_DIM}) floats")
    return frames.astype(np.float32), offsets


def check_corpus_motion(frames: np.ndarray, name: str, robot: RobotConfig | None = None) -> None:
    """Refuse a corpus motion that is not a plausible G1 motion: the checks of a motion
    file (:mod:`rbfm_sdk.motion_plausibility`: finite, unit quaternions, joints within the
    robot's ranges plus the margin, speeds between frames at 50 fps) except the start's — a
    corpus motion need not start standing. Errors name ``name``, the frame and the value."""
    from rbfm_sdk.motion_plausibility import Decoded, Source, check_motion

    f = np.asarray(frames, dtype=np.float64)
    decoded = Decoded(name=name, root_pos=f[:, 0:3], root_quat=f[:, 3:7], q=f[:, 7:],
                      keys=("root_pos", "root_quat", "joints"))
    source = Source(fps=float(FPS), fps_from="the corpus's rate", quat_order="wxyz",
                    order_from="the corpus format", order_stated=True)
    check_motion(decoded, source, robot, start=False)


def merge_corpora(corpora: Sequence[Corpus]) -> Corpus:
    """One corpus of several, back to back (motion names must stay unique: a name seen
    twice is an error naming both directories). The card lists each source's card."""
    if not corpora:
        raise CorpusError("no corpus to merge")
    if len(corpora) == 1:
        return corpora[0]
    seen: dict[str, Path] = {}
    for c in corpora:
        for r in c.records:
            if r["name"] in seen:
                raise CorpusError(f"motion {r['name']!r} is in both {seen[r['name']]} "
                                  f"and {c.root}")
            seen[r["name"]] = c.root
    offsets = np.cumsum([0] + [c.frames.shape[0] for c in corpora[:-1]])
    starts = [c.starts + o for c, o in zip(corpora, offsets, strict=True)]
    return Corpus(root=corpora[0].root, name="+".join(c.name for c in corpora),
                  frames=np.concatenate([c.frames for c in corpora]),
                  starts=np.concatenate(starts),
                  records=tuple(r for c in corpora for r in c.records),
                  part=np.concatenate([np.full(len(c.records), k, dtype=np.int64)
                                       for k, c in enumerate(corpora)]),
                  card={"merged": [dict(c.card, root=str(c.root)) for c in corpora]})


def to_heading_batch(frames: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Move windows ``(B, T, 36)`` into the heading frame of ``ref`` ``(B, 36)`` (yaw only).

    Quaternions come out with w >= 0, as :func:`rbfm_sdk.training.torch_frames.to_heading`.
    """
    origin = np.concatenate([ref[:, :2], np.zeros((ref.shape[0], 1))], axis=-1)[:, None, :]
    q_inv = math3d.from_yaw(-math3d.yaw(ref[:, 3:7]))[:, None, :]
    out = np.array(frames, dtype=np.float64, copy=True)
    out[..., 0:3] = math3d.rotate(q_inv, out[..., 0:3] - origin)
    q = math3d.mul(q_inv, out[..., 3:7])
    out[..., 3:7] = np.where(q[..., :1] < 0, -q, q)  # w >= 0 (within ±π of the new heading)
    return out
