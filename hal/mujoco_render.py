"""How the emulator is seen: offscreen frames for video (a camera tracking the pelvis, a
brighter headlight, fog for a horizon, marker spheres) and the passive on-screen viewer.
Nothing here changes what the physics reads."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from rbfm_sdk.errors import HalError

MARKER_SIZE = np.array([0.03, 0.0, 0.0])  # render_frame markers: sphere radius (m)
MARKER_RGBA = np.array([1.0, 0.45, 0.1, 1.0], dtype=np.float32)
SKY_RGBA = (0.75, 0.82, 0.9, 1.0)  # render_frame: the fog the floor fades into, the video's sky


class VideoCamera:
    """An offscreen renderer of one size with a camera tracking ``body_id`` (the pelvis)."""

    def __init__(self, model: Any, body_id: int, width: int, height: int) -> None:
        _light_for_video(model, width, height)
        self.size = (width, height)
        self.renderer = mujoco.Renderer(model, height, width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = body_id
        self.camera.distance, self.camera.azimuth, self.camera.elevation = 3.2, 135, -12

    def update(self, data: Any) -> None:
        """Take the scene from ``data`` (under the caller's lock, kinematics fresh)."""
        self.renderer.update_scene(data, camera=self.camera)

    def render(self, markers: Sequence[np.ndarray]) -> np.ndarray:
        """The frame (height, width, 3) uint8 of the last :meth:`update`, with an orange
        3 cm sphere at each of ``markers`` (world points)."""
        scene = self.renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = 1  # a horizon, not a hard edge
        for point in markers:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                MARKER_SIZE, np.asarray(point, dtype=np.float64),
                                np.eye(3).ravel(), MARKER_RGBA)
            scene.ngeom += 1
        frame: np.ndarray = self.renderer.render()
        return frame

    def close(self) -> None:
        self.renderer.close()


class PassiveViewer:
    """MuJoCo's on-screen viewer of ``model``/``data``, synced at most 60 times a second."""

    def __init__(self, model: Any, data: Any) -> None:
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise HalError("mujoco.viewer = True needs a display (DISPLAY is not set); "
                           "use render_frame() with MUJOCO_GL=egl for headless video")
        import mujoco.viewer

        self.viewer = mujoco.viewer.launch_passive(model, data)
        self.synced = 0.0

    def due(self) -> bool:
        return time.monotonic() - self.synced > 1 / 60

    def sync(self) -> None:
        """Sync (under the caller's lock)."""
        self.viewer.sync()
        self.synced = time.monotonic()

    def close(self) -> None:
        self.viewer.close()


def _light_for_video(model: Any, width: int, height: int) -> None:
    """Rendering-only settings of ``model`` (nothing the physics reads): an offscreen buffer
    of at least ``width`` × ``height``, a brighter headlight, and fog that fades the floor's
    far edge into a sky colour (no shadows: the sun is overhead, and they cost 60 % more
    time a 720p frame on a CPU)."""
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    model.vis.headlight.ambient[:] = 0.35
    model.vis.headlight.diffuse[:] = 0.55
    model.vis.headlight.specular[:] = 0.2
    model.vis.rgba.fog[:] = SKY_RGBA
    model.vis.map.fogstart, model.vis.map.fogend = 3.0, 12.0
