"""``--video out.mp4``: offscreen frames from a backend that renders (the emulator's
``render_frame``: a camera tracking the pelvis, lit, with shadows), 1280 × 720 at 25 fps,
the run's time and command overlaid, encoded with the ffmpeg binary shipped by the
``imageio-ffmpeg`` package.

Rendering is software GL on a CPU (~0.16 s a 720p frame here, measured at load ~5.7), so
video is for lockstep runs, where it costs wall time but no deadlines.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.base import Renderable, RobotBackend

if TYPE_CHECKING:
    from rbfm_sdk.runtime.loop import ControlLoop

SKY_TOP = np.array([0.45, 0.6, 0.8])  # the sky's colour at the frame's top (RGB, 0-1) ...
SKY_HORIZON = np.array([0.75, 0.82, 0.9])  # ... and at the horizon (the emulator's fog)


class VideoRecorder:
    """Grabs one frame every ``round(50 / fps)`` ticks and streams it to ``path``;
    ``markers()`` (if given) names world points to draw in each frame (the reaching target);
    ``caption(tick)`` (if given) a line of text drawn in the frame's top left corner."""

    def __init__(self, backend: RobotBackend, path: str, *, fps: int = 25, width: int = 1280,
                 height: int = 720, control_hz: int = 50,
                 markers: Callable[[], Sequence[np.ndarray]] | None = None,
                 caption: Callable[[int], str] | None = None) -> None:
        if not isinstance(backend, Renderable):
            raise ConfigError(f"--video: backend {backend.name!r} cannot render frames")
        try:
            import imageio_ffmpeg
        except ModuleNotFoundError as exc:
            raise ConfigError("--video needs the imageio-ffmpeg package: "
                              "pip install imageio-ffmpeg") from exc
        self._render = backend.render_frame
        self._markers = markers
        self._caption = caption
        self._every = max(1, round(control_hz / fps))
        self._size = (width, height)
        rows = np.linspace(0.0, 1.0, height)[:, None]
        self._sky = (255 * (SKY_TOP + rows * (SKY_HORIZON - SKY_TOP))).astype(np.uint8)
        self._font = _font(max(14, height // 30))
        self._writer: Any = imageio_ffmpeg.write_frames(path, self._size, fps=fps,
                                                        macro_block_size=8)
        self._writer.send(None)  # start the generator
        self.frames = 0

    def on_tick(self, tick: int) -> None:
        if tick % self._every == 0:
            marks = self._markers() if self._markers is not None else ()
            frame = self._render(self._size[0], self._size[1], markers=marks) if marks \
                else self._render(self._size[0], self._size[1])
            frame = self._compose(frame, tick)
            self._writer.send(frame.tobytes())
            self.frames += 1

    def _compose(self, frame: np.ndarray, tick: int) -> np.ndarray:
        """The sky where nothing was drawn (pure black: the void beyond the floor), then the
        caption."""
        void = ~frame.any(axis=2)
        if void.any():
            frame = frame.copy()
            rows = np.nonzero(void)[0]
            frame[void] = self._sky[rows]  # (height, 3): one colour a row
        if self._caption is None or self._font is None:
            return frame
        from PIL import Image, ImageDraw

        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img, "RGBA")
        text = self._caption(tick)
        box = draw.textbbox((16, 12), text, font=self._font)
        draw.rectangle((box[0] - 8, box[1] - 6, box[2] + 8, box[3] + 6), fill=(0, 0, 0, 140))
        draw.text((16, 12), text, font=self._font, fill=(255, 255, 255, 255))
        return np.asarray(img)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _font(size_px: int) -> Any:
    """Pillow's built-in font at ``size_px`` (``None`` without Pillow: no caption)."""
    try:
        from PIL import ImageFont
    except ModuleNotFoundError:
        return None
    return ImageFont.load_default(size=size_px)


def loop_caption(loop: ControlLoop) -> Callable[[int], str]:
    """The video's overlay for ``loop``: run time, the supervisor's mode, the command."""

    def caption(tick: int) -> str:
        s = loop.status()
        target = loop.commands.target_w
        what = (f'"{s.text}"' if s.text else "") + (
            f"  target ({target[0]:.2f}, {target[1]:.2f}, {target[2]:.2f}) m"
            if target is not None else "")
        return f"t {s.run_time_s:6.2f} s   {s.mode}   {what}".rstrip()

    return caption
