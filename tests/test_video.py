"""``--video``: 720p frames from the real emulator (offscreen EGL), the sky where nothing was
drawn and the caption in the corner; a real mp4 through imageio-ffmpeg."""

from __future__ import annotations

import numpy as np

from rbfm_sdk.hal import create_backend
from rbfm_sdk.runtime.video import SKY_TOP, VideoRecorder


def test_frames_are_720p_with_the_sky_and_the_caption(robot, tmp_path):
    with create_backend("mujoco", robot) as sim:
        raw = sim.render_frame(1280, 720)  # larger than the model's default 640 x 480 buffer
        video = VideoRecorder(sim, str(tmp_path / "v.mp4"), caption=lambda k: f"tick {k}")
        plain = VideoRecorder(sim, str(tmp_path / "w.mp4"))
        framed, bare = video._compose(raw, 7), plain._compose(raw, 7)
        for k in range(8):
            video.on_tick(k)
        video.close()
        plain.close()
    assert raw.shape == (720, 1280, 3)
    void = ~raw.any(axis=2)
    assert void[0].all() and not void[-1].any()  # the top row is the void, the bottom floor
    np.testing.assert_allclose(bare[0, 640], 255 * SKY_TOP, atol=1)  # sky, not black
    assert np.array_equal(bare[~void], raw[~void])  # what was drawn is left as it was
    corner = (slice(0, 60), slice(0, 200))
    assert not np.array_equal(framed[corner], bare[corner])  # the caption is there
    assert np.array_equal(framed[100:], bare[100:])  # and only there
    assert video.frames == 4  # ticks 0, 2, 4, 6: one frame every 2 ticks at 25 fps
    assert (tmp_path / "v.mp4").stat().st_size > 1000
