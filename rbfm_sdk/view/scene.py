"""The G1 drawn in the page: the project's MJCF geoms, posed by MuJoCo's forward kinematics.

The model (:func:`rbfm_sdk.g1_model.build_model`) has no meshes: its geoms are capsules,
spheres and boxes (the collision envelope and the sole spheres). Each kind becomes one viser
*batched* mesh — a unit sphere, a unit cylinder, a unit box, every geom an instance scaled to
its size (a capsule: a cylinder and two spheres) — so that one pose of the whole robot is
three messages to the browser, not one per body. A pose is a 36-dim frame (root position,
root quaternion wxyz, 29 joints in Unitree SDK order), which is MuJoCo's ``qpos`` as it is:
``mj_kinematics`` on a private :class:`mujoco.MjData` gives every geom's world pose.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.motion import FRAME_DIM

_SPHERE, _CYLINDER, _BOX = "sphere", "cylinder", "box"
ROBOT_COLOR = (60, 110, 210)  # the measured robot (blue; the tests find it by its hue)
GHOST_COLOR = (255, 150, 40)  # the plan


def _unit_meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Vertices and faces of a unit sphere (radius 1), a unit cylinder (radius 1, height 1
    along z, centred) and a box of half-extent 1."""
    import trimesh  # viser's own dependency

    meshes = {_SPHERE: trimesh.creation.icosphere(subdivisions=2, radius=1.0),
              _CYLINDER: trimesh.creation.cylinder(radius=1.0, height=1.0, sections=16),
              _BOX: trimesh.creation.box(extents=(2.0, 2.0, 2.0))}
    return {k: (np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.uint32))
            for k, m in meshes.items()}


class RobotGeometry:
    """Every geom of the robot's MJCF as instances of the three unit meshes, and their world
    poses for a frame (:meth:`pose`)."""

    def __init__(self, robot: RobotConfig) -> None:
        import mujoco

        from rbfm_sdk.g1_model import build_model

        self._mj = mujoco
        self.model = build_model(robot, floor=False)
        self.data = mujoco.MjData(self.model)  # private: never the emulator's
        m = self.model
        t = mujoco.mjtGeom
        kinds = np.asarray(m.geom_type)
        size = np.asarray(m.geom_size, dtype=np.float64)
        self._caps = np.flatnonzero(kinds == int(t.mjGEOM_CAPSULE))
        self._spheres = np.flatnonzero(kinds == int(t.mjGEOM_SPHERE))
        self._boxes = np.flatnonzero(kinds == int(t.mjGEOM_BOX))
        r, h = size[self._caps, 0], size[self._caps, 1]
        self._cap_half = h
        self.meshes = _unit_meshes()
        # per-instance scales, fixed: spheres (geom spheres, then two caps per capsule)
        self.scales = {
            _SPHERE: np.repeat(np.concatenate([size[self._spheres, 0], r, r])[:, None], 3, 1),
            _CYLINDER: np.stack([r, r, 2.0 * h], axis=1),
            _BOX: size[self._boxes],
        }
        self.counts = {k: len(v) for k, v in self.scales.items()}
        self._quat = np.zeros((m.ngeom, 4))

    def pose(self, frame: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World positions ``(N, 3)`` and quaternions wxyz ``(N, 4)`` of every instance for
        one 36-dim frame (the root quaternion is normalised first)."""
        frame = np.asarray(frame, dtype=np.float64)
        if frame.shape != (FRAME_DIM,) or not np.isfinite(frame).all():
            raise ValueError(f"frame: shape {frame.shape} or non-finite values")
        d = self.data
        d.qpos[:] = frame
        q = d.qpos[3:7]
        q /= np.linalg.norm(q) or 1.0
        self._mj.mj_kinematics(self.model, d)
        xpos, xmat = d.geom_xpos, d.geom_xmat
        for g in range(self.model.ngeom):
            self._mj.mju_mat2Quat(self._quat[g], xmat[g])
        c = self._caps
        axis = xmat[c].reshape(-1, 3, 3)[:, :, 2] * self._cap_half[:, None]
        quat = self._quat
        return {
            _SPHERE: (np.concatenate([xpos[self._spheres], xpos[c] + axis, xpos[c] - axis]),
                      np.concatenate([quat[self._spheres], quat[c], quat[c]])),
            _CYLINDER: (xpos[c].copy(), quat[c].copy()),
            _BOX: (xpos[self._boxes].copy(), quat[self._boxes].copy()),
        }

    def poses(self, frames: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """:meth:`pose` of several frames, instances concatenated frame after frame."""
        each = [self.pose(f) for f in frames]
        return {k: (np.concatenate([p[k][0] for p in each]),
                    np.concatenate([p[k][1] for p in each])) for k in self.scales}


class RobotDrawing:
    """``copies`` robots in the page (one batched mesh per kind); :meth:`show` poses them.
    Fewer frames than copies repeat the last one; none hides the drawing."""

    def __init__(self, scene: Any, name: str, geometry: RobotGeometry, *, copies: int = 1,
                 color: tuple[int, int, int] = ROBOT_COLOR, opacity: float | None = None,
                 frame: np.ndarray | None = None) -> None:
        self.geometry = geometry
        self.copies = copies
        start = np.tile(frame if frame is not None else _standing(geometry), (copies, 1))
        poses = geometry.poses(start)
        self.handles: dict[str, Any] = {}
        for kind, (vertices, faces) in geometry.meshes.items():
            if not geometry.counts[kind]:
                continue
            pos, quat = poses[kind]
            self.handles[kind] = scene.add_batched_meshes_simple(
                f"{name}/{kind}", vertices, faces, batched_wxyzs=quat, batched_positions=pos,
                batched_scales=np.tile(geometry.scales[kind], (copies, 1)),
                batched_colors=color, opacity=opacity, lod="off",
                cast_shadow=False, receive_shadow=False,  # software WebGL: no shadow pass
                visible=frame is not None)
        self.visible = frame is not None

    def show(self, frames: np.ndarray | None) -> None:
        if frames is None or len(frames) == 0:
            if self.visible:
                for h in self.handles.values():
                    h.visible = False
                self.visible = False
            return
        frames = np.asarray(frames, dtype=np.float64).reshape(-1, FRAME_DIM)[: self.copies]
        if len(frames) < self.copies:
            frames = np.concatenate([frames, np.repeat(frames[-1:], self.copies - len(frames), 0)])
        poses = self.geometry.poses(frames)
        for kind, h in self.handles.items():
            pos, quat = poses[kind]
            h.batched_positions = pos.astype(np.float32)
            h.batched_wxyzs = quat.astype(np.float32)
        if not self.visible:
            for h in self.handles.values():
                h.visible = True
            self.visible = True


def _standing(geometry: RobotGeometry) -> np.ndarray:
    """The model's default keyframe (standing at the origin) as a frame."""
    m = geometry.model
    return np.asarray(m.key_qpos[0] if m.nkey else m.qpos0, dtype=np.float64).copy()
