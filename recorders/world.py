"""The 3D frame both sinks draw in (Rerun's ``world``, the MCAP's ``world`` in /tf).

z is up (the frame's gravity estimate); x follows the bricks' dominant long axis modulo
90 degrees (:func:`~jenga_stream.selection.filters.gravity_frame`), so a pallet's rows
line up with the grid; the origin is horizontally at the median drawn brick and
vertically at the camera, so a brick's z is its height as the selection uses it. The
frame is rebuilt every frame (no odometry): the stack stays put while the camera moves.
Without a usable gravity estimate the camera's -y ("image up") stands in for up
(``up_from_gravity`` False), and the sinks say so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jenga_stream.gravity import GravityEstimate
from jenga_stream.results import FrameResult
from jenga_stream.selection.filters import ObjectBox, gravity_frame

F64 = NDArray[np.float64]

CAMERA_UP = np.array([0.0, -1.0, 0.0])  # OpenCV optical frame: image up is -y


@dataclass(frozen=True)
class WorldFrame:
    world_from_cam: F64  # (3, 3) rotation
    origin: F64  # (3,) the world origin in camera-frame axes rotated by world_from_cam
    up_from_gravity: bool  # False: image up stood in for gravity
    drawn: NDArray[np.int64]  # the candidates with a pose to draw (see :func:`drawn`)

    @property
    def camera_position(self) -> F64:
        """The camera's centre in the world frame."""
        return -self.origin

    def to_world(self, cam_from_obj: F64) -> tuple[F64, F64]:
        """Poses (N, 4, 4) -> (centres (N, 3), rotations (N, 3, 3)) in the world frame."""
        t = np.asarray(cam_from_obj, dtype=np.float64).reshape(-1, 4, 4)
        centres = t[:, :3, 3] @ self.world_from_cam.T - self.origin
        rot = np.einsum("ij,njk->nik", self.world_from_cam, t[:, :3, :3])
        return centres, rot


def drawn(result: FrameResult) -> NDArray[np.int64]:
    """Indices of the candidates with a pose to draw (PnP succeeded, finite)."""
    p = result.poses
    return np.flatnonzero(p.ok & np.isfinite(p.cam_from_obj).all(axis=(1, 2)))


def world_frame(
    result: FrameResult | None, gravity: GravityEstimate | None, box: ObjectBox
) -> WorldFrame:
    """The frame of one frame's drawing (see the module docstring)."""
    up = None if gravity is None else gravity.usable_up
    shown = np.zeros(0, np.int64) if result is None else drawn(result)
    poses = np.zeros((0, 4, 4)) if result is None else result.poses.cam_from_obj[shown]
    rot = gravity_frame(poses[:, :3, :3], CAMERA_UP if up is None else up, box)
    origin = np.zeros(3)
    if len(poses):  # centre the stack; keep z = height relative to the camera
        origin[:2] = np.median(poses[:, :3, 3] @ rot.T, axis=0)[:2]
    return WorldFrame(rot, origin, up is not None, shown)


def centred_box(extents: tuple[float, float, float] | F64) -> ObjectBox:
    """The object's model-frame bounding box, centred on its origin (metres); both sinks
    draw bricks with it and take it from the pipeline's object model."""
    half = np.asarray(extents, dtype=np.float64).reshape(3) / 2.0
    if not np.all(half > 0):
        raise ValueError(f"object_extents must be positive metres, got {tuple(extents)}")
    return ObjectBox.from_vertices(np.stack([-half, half]))
