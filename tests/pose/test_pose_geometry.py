"""Surface code, symmetry canonicalisation, ray casting and the PnP round trip."""

import numpy as np
import pytest

from jenga_stream.geometry import (
    axis_angle,
    invert,
    look_at,
    make_transform,
    project,
    rotation_angle,
    transform_points,
)
from jenga_stream.pose.decoding import RoI, correspondences, solve_pnp
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.raycast import ConvexShape, surface_points
from jenga_stream.pose.symmetry import canonical_pose, canonical_rotation

K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
BITS = (
    17  # the shipped code length: decoding bias < 0.1 deg at a 64 x 64 code map (d = 16: 0.13 deg)
)


@pytest.fixture(scope="module")
def code(shipped_settings_code) -> SurfaceCode:
    return shipped_settings_code


@pytest.fixture(scope="module")
def shape(brick) -> ConvexShape:
    return ConvexShape.from_mesh(brick.mesh)


def depth_inside(shape: ConvexShape, pts: np.ndarray) -> np.ndarray:
    """Distance from points inside a convex shape to its surface (negative outside)."""
    return (shape.offsets[None] - pts @ shape.normals.T).min(axis=1)


def test_encoding_is_balanced_and_every_code_is_on_the_surface(code, shape) -> None:
    counts = np.bincount(code.sample_codes, minlength=2**BITS)
    assert counts.min() >= 1 and counts.max() - counts.min() <= 1
    assert np.abs(depth_inside(shape, code.centres)).max() < 0.5e-3  # within 0.5 mm
    # the first split halves the brick: bit 0 separates two compact halves
    top = code.to_bits(code.sample_codes)[:, 0].astype(bool)
    assert abs(top.mean() - 0.5) < 1e-9
    assert np.linalg.norm(code.samples[top].mean(0) - code.samples[~top].mean(0)) > 0.08
    assert (code.from_bits(code.to_bits(code.sample_codes)) == code.sample_codes).all()


def random_pose(rng: np.random.Generator) -> np.ndarray:
    eye = rng.normal(size=3)
    eye = eye / np.linalg.norm(eye) * rng.uniform(0.6, 1.5)
    eye[2] = abs(eye[2]) + 0.2
    return invert(look_at(eye, rng.normal(0, 0.02, 3), roll=rng.uniform(-np.pi, np.pi)))


def gt_code_image(code, shape, brick, cam_from_obj, n=64):
    uv = project(K, transform_points(cam_from_obj, brick.vertices))
    roi = RoI.around(np.array([*uv.min(0) + 0.5, *uv.max(0) + 0.5]))
    pts, hit = surface_points(shape, cam_from_obj, K, roi.cell_centres(n).reshape(-1, 2))
    codes = np.zeros(n * n, np.int64)
    codes[hit] = code.code_of(pts[hit])
    return roi, hit.reshape(n, n), codes.reshape(n, n)


@pytest.mark.parametrize("seed", range(5))
def test_gt_code_image_decodes_to_the_gt_pose(code, shape, brick, seed: int) -> None:
    cam_from_obj = random_pose(np.random.default_rng(seed))
    roi, mask, codes = gt_code_image(code, shape, brick, cam_from_obj)
    img, obj = correspondences(mask, codes, roi, code)
    est = solve_pnp(img, obj, K, max_points=len(img))
    assert est.ok and est.confidence > 0.95
    assert np.linalg.norm(est.cam_from_obj[:3, 3] - cam_from_obj[:3, 3]) < 1e-3
    assert np.degrees(rotation_angle(est.cam_from_obj[:3, :3].T @ cam_from_obj[:3, :3])) < 0.1


def test_refining_on_all_inliers_of_a_subsample_is_exact(code, shape, brick) -> None:
    """RANSAC on 100 of the correspondences, LM on the inliers among all of them (the
    ``refine_on_all`` option): exact codes give the GT pose, closer than LM on the 100
    alone, and ``n_inliers`` counts the subsample."""
    cam_from_obj = random_pose(np.random.default_rng(11))
    roi, mask, codes = gt_code_image(code, shape, brick, cam_from_obj)
    img, obj = correspondences(mask, codes, roi, code)
    assert len(img) > 1000
    angles = {}
    for on_all in (False, True):
        est = solve_pnp(img, obj, K, max_points=100, refine_on_all=on_all)
        assert est.ok and est.n_correspondences == 100 and est.n_inliers <= 100
        assert np.linalg.norm(est.cam_from_obj[:3, 3] - cam_from_obj[:3, 3]) < 1e-3
        angles[on_all] = np.degrees(
            rotation_angle(est.cam_from_obj[:3, :3].T @ cam_from_obj[:3, :3])
        )
    assert angles[True] < 0.1 and angles[True] < angles[False] < 0.5


def test_raycast_points_lie_on_the_surface_and_reproject(shape, brick) -> None:
    cam_from_obj = random_pose(np.random.default_rng(7))
    uv = np.random.default_rng(0).uniform([200, 150], [440, 330], size=(2000, 2))
    pts, hit = surface_points(shape, cam_from_obj, K, uv)
    assert hit.sum() > 50
    assert np.abs(depth_inside(shape, pts[hit])).max() < 1e-9
    assert np.allclose(project(K, transform_points(cam_from_obj, pts[hit])), uv[hit], atol=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_canonicalisation_idempotent_and_shared_by_all_symmetric_poses(brick, seed: int) -> None:
    syms = np.stack(brick.symmetries)
    rng = np.random.default_rng(seed)
    rotations = [axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))]
    rotations += [axis_angle([0, 0, 1], np.pi / 2), axis_angle([1, 0, 0], np.pi / 2)]  # exact ties
    for r in rotations:
        pose = make_transform(r, [0.1, 0.0, 1.0])
        canon = canonical_pose(pose, syms)
        assert np.allclose(canonical_pose(canon, syms), canon)
        for s in syms:
            assert np.allclose(canonical_pose(pose @ s, syms), canon, atol=1e-9)
        # the chosen equivalent is the one with the smallest rotation angle
        angles = [rotation_angle(r @ s[:3, :3]) for s in syms]
        assert rotation_angle(canonical_rotation(r, syms)[0]) == pytest.approx(min(angles))


def test_prefix_decoding_reads_coarser_groups(code) -> None:
    from jenga_stream.pose.decoding import level_centres, prefix_points

    levels = level_centres(code.centres)
    assert len(levels) == BITS + 1 and np.allclose(levels[BITS], code.centres)
    # a k-bit prefix group's point is the mean of the samples whose codes share the prefix
    for k in (1, 3, 6):
        prefix = code.sample_codes >> (BITS - k)
        for g in (0, 2**k - 1):
            assert np.allclose(levels[k][g], code.samples[prefix == g].mean(axis=0), atol=2e-3)
    rng = np.random.default_rng(0)
    codes = rng.integers(0, 2**BITS, 50)
    depth = rng.integers(1, BITS + 1, 50)
    pts = prefix_points(codes, depth, levels)
    for c, d, p in zip(codes, depth, pts, strict=True):
        assert np.allclose(p, levels[d][c >> (BITS - d)])
    assert np.allclose(prefix_points(codes, np.full(50, BITS), levels), code.centres[codes])


@pytest.mark.parametrize("bits", [BITS, 24, 25, 26])
def test_codes_and_sure_depth_read_bit_by_bit(bits: int) -> None:
    from jenga_stream.pose.decoding import read_codes

    margin = 0.25
    thr = np.log((0.5 + margin) / (0.5 - margin))
    rng = np.random.default_rng(1)
    logits = rng.normal(0, 2.5, (7, 5, bits)).astype(np.float32)
    logits[0, 0] = 5.0  # every bit sure and set
    logits[0, 1] = -5.0  # every bit sure and clear
    logits[0, 2, 3] = 0.0  # an exact zero: clear, and unsure
    logits[0, 3, 0] = np.float32(thr) * 1.0001  # just sure
    logits[0, 4, :] = 0.1  # the first bit unsure
    codes, depth = read_codes(logits, margin)
    assert codes.shape == depth.shape == (7, 5)
    for idx in np.ndindex(7, 5):
        bit_values = logits[idx] > 0
        want = sum(int(b) << (bits - 1 - i) for i, b in enumerate(bit_values))
        unsure = np.flatnonzero(np.abs(logits[idx]) < thr)
        assert codes[idx] == want
        assert depth[idx] == (unsure[0] if len(unsure) else bits)
    assert codes[0, 0] == 2**bits - 1 and depth[0, 0] == bits
    assert codes[0, 1] == 0 and depth[0, 4] == 0


def test_cells_of_many_rois_at_once_equal_each_roi_s_cell_centres() -> None:
    from jenga_stream.pose.decoding import cells_uv

    rng = np.random.default_rng(2)
    rois = [RoI(*rng.uniform([-20, -20, 5], [600, 450, 200])) for _ in range(4)]
    n = 64
    sel = rng.random((4, n, n)) < 0.3
    which, rows, cols = np.nonzero(sel)
    got = cells_uv(rois, n, which, rows, cols)
    want = np.concatenate([r.cell_centres(n)[s] for r, s in zip(rois, sel, strict=True)])
    assert np.array_equal(got, want)  # bit for bit: the PnP sees the same points
