"""pyrender vs the numpy raster: the pixel convention and mask agreement."""

import numpy as np
import pyrender
import pytest

import jenga_stream.render  # noqa: F401  (selects EGL before pyrender touches GL)
from jenga_stream.geometry import (
    CV_FROM_GL,
    look_at,
    make_transform,
    project,
    rot_z,
    transform_points,
)
from jenga_stream.render.raster import silhouette

K = np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]])
W, H = 640, 480


def render_label_mask(model, cam_from_obj: np.ndarray, *, pixel_shift: float) -> np.ndarray:
    scene = pyrender.Scene()
    node = scene.add(pyrender.Mesh.from_trimesh(model.mesh), pose=cam_from_obj)
    cam = pyrender.IntrinsicsCamera(
        615.0, 615.0, 320.0 + pixel_shift, 240.0 + pixel_shift, znear=0.05, zfar=10
    )
    scene.add(cam, pose=CV_FROM_GL)  # world = OpenCV camera frame
    r = pyrender.OffscreenRenderer(W, H)
    try:
        seg, _ = r.render(
            scene, flags=pyrender.RenderFlags.SEG, seg_node_map={node: [255, 255, 255]}
        )
    finally:
        r.delete()
    return seg[..., 0] > 0


@pytest.fixture(scope="module")
def posed() -> np.ndarray:
    world_from_cam = look_at([0.5, -0.6, 0.7], [0.02, 0.01, 0.0], roll=0.3)
    return np.linalg.inv(world_from_cam) @ make_transform(rot_z(0.4), [0, 0, 0])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_raster_matches_pyrender_only_with_the_half_pixel_shift(brick, posed) -> None:
    raster = silhouette(brick.vertices, None, posed, K, W, H, convex=True).in_image(W, H)
    right = render_label_mask(brick, posed, pixel_shift=0.5)
    wrong = render_label_mask(brick, posed, pixel_shift=0.0)
    assert raster.sum() > 5000
    # exact up to pixel centres lying on an edge
    assert (raster ^ right).sum() <= 0.002 * raster.sum()
    assert iou(raster, right) > 0.998
    assert iou(raster, wrong) < iou(raster, right) - 0.005


def test_projected_corner_lands_on_the_rendered_corner(brick, posed) -> None:
    rendered = render_label_mask(brick, posed, pixel_shift=0.5)
    uv = project(K, transform_points(posed, brick.vertices))
    ys, xs = np.nonzero(rendered)
    # the extreme vertices in u and v are the silhouette's extreme pixels (pixel-centre rule)
    assert abs(xs.min() - np.ceil(uv[:, 0].min())) <= 1
    assert abs(xs.max() - np.floor(uv[:, 0].max())) <= 1
    assert abs(ys.min() - np.ceil(uv[:, 1].min())) <= 1
    assert abs(ys.max() - np.floor(uv[:, 1].max())) <= 1
    # the leftmost vertex's pixel is in the mask or next to it
    i = int(uv[:, 0].argmin())
    u, v = np.round(uv[i]).astype(int)
    assert rendered[v - 1 : v + 2, u - 1 : u + 2].any()


def test_triangle_raster_agrees_with_convex_raster(brick, posed) -> None:
    convex = silhouette(brick.vertices, None, posed, K, W, H, convex=True).in_image(W, H)
    tri = silhouette(brick.vertices, np.asarray(brick.mesh.faces), posed, K, W, H, convex=False)
    assert iou(convex, tri.in_image(W, H)) > 0.97


def test_silhouette_counts_the_part_outside_the_image(brick) -> None:
    # brick centred on the left image border: about half of it lies outside
    cam_from_obj = make_transform(np.eye(3), [-320.0 / 615.0 * 0.8, 0.0, 0.8])
    sil = silhouette(brick.vertices, None, cam_from_obj, K, W, H, convex=True)
    inside = sil.in_image(W, H).sum()
    assert 0.4 < inside / sil.count < 0.6
    x, _y, w, _h = sil.bbox()
    assert x < 0 and x + w > 0
    # the same view through an image window shifted by 320 px holds the whole silhouette:
    # its count must be the same, pixel for pixel
    k_shift = K.copy()
    k_shift[0, 2] += 320
    whole = silhouette(brick.vertices, None, cam_from_obj, k_shift, W, H, convex=True)
    assert whole.in_image(W, H).sum() == whole.count == sil.count


def test_silhouette_count_without_the_mask_is_exact(brick) -> None:
    from jenga_stream.render.raster import (
        convex_polygon_count,
        convex_polygon_mask,
        convex_silhouette_count,
    )

    rng = np.random.default_rng(7)
    for _ in range(200):
        pts = rng.uniform(-50, 250, (8, 2)) * rng.uniform(0.05, 1)
        box = (
            int(np.ceil(pts[:, 0].min())),
            int(np.ceil(pts[:, 1].min())),
            int(np.floor(pts[:, 0].max())),
            int(np.floor(pts[:, 1].max())),
        )
        assert convex_polygon_count(pts, box) == convex_polygon_mask(pts, box).sum()
    square = np.array([[10, 10], [20, 10], [20, 20], [10, 20]], float)  # centres on edges
    assert convex_polygon_count(square, (10, 10, 20, 20)) == 121
    for x_shift in (0.0, 0.3, 0.45):  # partly outside the image too
        t = make_transform(np.eye(3), [x_shift * 0.8 * 640 / 615, 0.05, 0.8])
        full = silhouette(brick.vertices, None, t, K, W, H, convex=True)
        assert convex_silhouette_count(brick.vertices, t, K, W, H) == full.count
