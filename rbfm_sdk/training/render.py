"""Contact sheets of motions rendered with ``mujoco.Renderer`` (headless: ``MUJOCO_GL=egl``).

One row per motion, ``n_cols`` evenly spaced frames, the camera following the pelvis;
the row's label is drawn on its first image when Pillow is installed (the PNG itself is
written with zlib alone).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.motion import FPS


def render_rows(robot: RobotConfig, motions: Sequence[np.ndarray], labels: Sequence[str],
                out_png: str | Path, n_cols: int = 8, height: int = 200, width: int = 240,
                target_w: Sequence[np.ndarray | None] | None = None) -> Path:
    """Render ``motions`` (each ``(T, 36)`` world frame) into one PNG sheet."""
    import mujoco

    from rbfm_sdk.g1_model import build_model

    model = build_model(robot)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 2.6, 140.0, -12.0
    sheet = np.zeros((len(motions) * height, n_cols * width, 3), dtype=np.uint8)
    for r, (frames, label) in enumerate(zip(motions, labels, strict=True)):
        idx = np.linspace(0, frames.shape[0] - 1, n_cols).round().astype(int)
        tgt = None if target_w is None else target_w[r]
        for c, i in enumerate(idx):
            data.qpos[:] = frames[i]
            mujoco.mj_forward(model, data)
            cam.lookat[:] = [frames[i, 0], frames[i, 1], 0.6]
            renderer.update_scene(data, cam)
            if tgt is not None:
                _add_marker(renderer.scene, np.asarray(tgt, np.float64))
            img = _caption(renderer.render(), f"t={i / FPS:.1f}s", label[:38] if c == 0 else "")
            sheet[r * height:(r + 1) * height, c * width:(c + 1) * width] = img
    renderer.close()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_png(out, sheet)
    return out


def _caption(img: np.ndarray, bottom: str, top: str) -> np.ndarray:
    try:
        from PIL import Image, ImageDraw
    except ModuleNotFoundError:
        return img
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    draw.text((4, img.shape[0] - 14), bottom, fill=(255, 255, 255))
    if top:
        draw.text((4, 4), top, fill=(255, 255, 0))
    return np.asarray(pil)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 image as an 8-bit RGB PNG."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(tag: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + tag + body + struct.pack(
            ">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    path.write_bytes(png)


def _add_marker(scene, pos: np.ndarray) -> None:  # noqa: ANN001 - mujoco.MjvScene
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.04, 0, 0]), pos,
                        np.eye(3).flatten(), np.array([1.0, 0.2, 0.2, 1.0], np.float32))
    scene.ngeom += 1
