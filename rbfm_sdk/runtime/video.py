"""``--video out.mp4``: offscreen frames from a backend that renders (the emulator's
``render_frame``), encoded with the ffmpeg binary shipped by the ``imageio-ffmpeg`` package.

Rendering is software GL on a CPU (~60 ms a frame), so video is for lockstep runs, where
it costs wall time but no deadlines.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.base import RobotBackend


class VideoRecorder:
    """Grabs one frame every ``round(50 / fps)`` ticks and streams it to ``path``;
    ``markers()`` (if given) names world points to draw in each frame (the reaching target)."""

    def __init__(self, backend: RobotBackend, path: str, *, fps: int = 25, width: int = 480,
                 height: int = 360, control_hz: int = 50,
                 markers: Callable[[], Sequence[np.ndarray]] | None = None) -> None:
        render = getattr(backend, "render_frame", None)
        if render is None:
            raise ConfigError(f"--video: backend {backend.name!r} cannot render frames")
        try:
            import imageio_ffmpeg
        except ModuleNotFoundError as exc:
            raise ConfigError("--video needs the imageio-ffmpeg package: "
                              "pip install imageio-ffmpeg") from exc
        self._render = render
        self._markers = markers
        self._every = max(1, round(control_hz / fps))
        self._size = (width, height)
        self._writer: Any = imageio_ffmpeg.write_frames(path, self._size, fps=fps,
                                                        macro_block_size=8)
        self._writer.send(None)  # start the generator
        self.frames = 0

    def on_tick(self, tick: int) -> None:
        if tick % self._every == 0:
            marks = self._markers() if self._markers is not None else ()
            frame = self._render(self._size[0], self._size[1], markers=marks) if marks \
                else self._render(self._size[0], self._size[1])
            self._writer.send(frame.tobytes())
            self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
