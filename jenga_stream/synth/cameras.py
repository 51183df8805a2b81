"""Camera poses in a spherical shell around the stack (upper hemisphere)."""

from __future__ import annotations

import numpy as np

from jenga_stream.geometry import invert, look_at, transform_points
from jenga_stream.scene import CameraIntrinsics
from jenga_stream.synth.config import CameraConfig


def intrinsics(cfg: CameraConfig) -> CameraIntrinsics:
    return CameraIntrinsics(cfg.width, cfg.height, cfg.fx, cfg.fy, cfg.cx, cfg.cy)


def sample_camera(
    rng: np.random.Generator,
    cfg: CameraConfig,
    centre: np.ndarray,
    points_world: np.ndarray,
    *,
    room_half_size: float,
    room_height: float,
) -> np.ndarray:
    """``world_from_cam`` looking at ``centre`` (with jitter and roll).

    Rejection-samples until every point of ``points_world`` (the brick
    vertices) lies at least ``min_depth_m`` in front of the camera and the
    camera is inside the room.
    """
    for _ in range(200):
        dist = rng.uniform(*cfg.distance_range_m)
        elev = np.deg2rad(rng.uniform(*cfg.elevation_range_deg))
        azim = rng.uniform(0.0, 2.0 * np.pi)
        eye = centre + dist * np.array(
            [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)]
        )
        target = centre + rng.normal(0.0, cfg.target_jitter_m, size=3)
        roll = np.deg2rad(rng.uniform(*cfg.roll_range_deg))
        inside = np.all(np.abs(eye[:2]) < room_half_size - 0.1) and 0.1 < eye[2] < room_height - 0.1
        if not inside:
            continue
        world_from_cam = look_at(eye, target, roll=roll)
        depth = transform_points(invert(world_from_cam), points_world)[:, 2]
        if float(depth.min()) >= cfg.min_depth_m:
            return world_from_cam
    raise RuntimeError("no camera pose satisfies the shell/room/min-depth constraints")
