"""Amodal silhouettes at estimated poses vs pyrender, and the visibility ratio."""

import numpy as np
import pyrender
import pytest

import jenga_stream.render  # noqa: F401  (selects EGL before pyrender touches GL)
from jenga_stream.geometry import CV_FROM_GL, look_at, make_transform, rot_z
from jenga_stream.selection.silhouette import amodal_counts, visibility_ratios

K = np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]])
W, H = 640, 480


def pyrender_count(model, cam_from_obj: np.ndarray) -> tuple[int, int]:
    """(pixels in the 640x480 image, pixels on the 3x canvas around it) from pyrender."""
    scene = pyrender.Scene()
    node = scene.add(pyrender.Mesh.from_trimesh(model.mesh), pose=cam_from_obj)
    # the canvas: 3W x 3H, the image in its middle (principal point shifted by W, H)
    cam = pyrender.IntrinsicsCamera(615.0, 615.0, 320.5 + W, 240.5 + H, znear=0.05, zfar=10)
    scene.add(cam, pose=CV_FROM_GL)
    r = pyrender.OffscreenRenderer(3 * W, 3 * H)
    try:
        seg, _ = r.render(
            scene, flags=pyrender.RenderFlags.SEG, seg_node_map={node: [255, 255, 255]}
        )
    finally:
        r.delete()
    mask = seg[..., 0] > 0
    return int(mask[H : 2 * H, W : 2 * W].sum()), int(mask.sum())


@pytest.mark.parametrize("u_offset", [0.0, 0.25, 0.45])
def test_amodal_count_matches_pyrender_including_outside_the_image(brick, u_offset) -> None:
    # brick moved towards the right border: a growing part lies outside the image
    world_from_cam = look_at([0.5, -0.6, 0.7], [0.02, 0.01, 0.0], roll=0.3)
    cam_from_obj = np.linalg.inv(world_from_cam) @ make_transform(rot_z(0.4), [0, 0, 0])
    cam_from_obj[0, 3] += u_offset * cam_from_obj[2, 3] * W / 615.0
    inside, canvas = pyrender_count(brick, cam_from_obj)
    count = amodal_counts(brick, cam_from_obj[None], K, W, H)[0]
    assert canvas > 5000
    assert abs(count - canvas) <= 0.003 * canvas
    if u_offset > 0.4:  # a good part is outside: the amodal count must see it
        assert inside < 0.8 * canvas
        assert visibility_ratios(np.array([inside]), np.array([count]))[0] == pytest.approx(
            inside / canvas, abs=0.01
        )


def test_pose_behind_the_camera_has_no_silhouette(brick) -> None:
    behind = make_transform(np.eye(3), [0.0, 0.0, -0.5])
    nan_pose = np.full((4, 4), np.nan)
    counts = amodal_counts(brick, np.stack([behind, nan_pose]), K, W, H)
    assert np.isnan(counts).all()
    assert np.isnan(visibility_ratios(np.array([100.0, 100.0]), counts)).all()


def test_visibility_ratio_is_a_clipped_fraction() -> None:
    r = visibility_ratios(np.array([50.0, 120.0, 0.0, 5.0]), np.array([100.0, 100.0, 80.0, 0.0]))
    assert r[:3].tolist() == [0.5, 1.0, 0.0]
    assert np.isnan(r[3])
