"""The generated BOP/COCO split, checked against independent computations."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from conftest import generate_cli
from pycocotools.coco import COCO

from jenga_stream.dataset.bop import scene_dirs
from jenga_stream.synth.config import ImuConfig

BOP_CAMERA = {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
BOP_GT = {"cam_R_m2c", "cam_t_m2c", "obj_id"}
BOP_INFO = {
    "bbox_obj",
    "bbox_visib",
    "px_count_all",
    "px_count_valid",
    "px_count_visib",
    "visib_fract",
}


def load(scene: Path, name: str) -> dict:
    return json.loads((scene / f"{name}.json").read_text())


def read_mask(path: Path) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert m is not None, path
    return m > 0


def instances(root: Path):
    for scene in scene_dirs(root / "test"):
        gt, info, cam = (
            load(scene, "scene_gt"),
            load(scene, "scene_gt_info"),
            load(scene, "scene_camera"),
        )
        for im in gt:
            for gt_id, (g, i) in enumerate(zip(gt[im], info[im], strict=True)):
                yield scene, int(im), gt_id, g, i, cam[im]


def test_layout_and_bop_field_names(small_dataset: Path) -> None:
    assert (small_dataset / "models" / "obj_000001.ply").is_file()
    info = json.loads((small_dataset / "models" / "models_info.json").read_text())["1"]
    assert 260 < info["diameter"] < 280  # millimetres
    scenes = scene_dirs(small_dataset / "test")
    assert [s.name for s in scenes] == ["000000", "000001"]
    for scene in scenes:
        cam, gt, gti = (
            load(scene, "scene_camera"),
            load(scene, "scene_gt"),
            load(scene, "scene_gt_info"),
        )
        ids = [str(i) for i in range(10)]
        assert sorted(cam, key=int) == sorted(gt, key=int) == sorted(gti, key=int) == ids
        for im in cam:
            assert set(cam[im]) == BOP_CAMERA
            assert (scene / "rgb" / f"{int(im):06d}.jpg").is_file()
            depth = cv2.imread(str(scene / "depth" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16 and depth.shape == (480, 640)
            assert 20 <= len(gt[im]) <= 60
            for g, i in zip(gt[im], gti[im], strict=True):
                assert set(g) == BOP_GT and BOP_INFO | {"graspable"} == set(i)
                # millimetres: bricks are 0.2 .. 3 m from the camera
                assert 200 < np.linalg.norm(g["cam_t_m2c"]) < 3000
                r = np.array(g["cam_R_m2c"]).reshape(3, 3)
                assert np.allclose(r @ r.T, np.eye(3), atol=1e-9)
            assert any(i["graspable"] for i in gti[im])


def test_masks_counts_and_visib_fract_agree(small_dataset: Path) -> None:
    n = 0
    for scene, im, gt_id, _g, info, _cam in instances(small_dataset):
        amodal = read_mask(scene / "mask" / f"{im:06d}_{gt_id:06d}.png")
        modal = read_mask(scene / "mask_visib" / f"{im:06d}_{gt_id:06d}.png")
        assert not (modal & ~amodal).any(), "modal mask must be a subset of the amodal mask"
        assert info["px_count_visib"] == modal.sum()
        # px_count_all counts the silhouette outside the image too (BOP toolkit definition)
        assert info["px_count_all"] >= amodal.sum()
        x, y, w, h = info["bbox_obj"]
        if x >= 0 and y >= 0 and x + w <= 640 and y + h <= 480:
            assert info["px_count_all"] == amodal.sum()
        assert info["visib_fract"] == pytest.approx(info["px_count_visib"] / info["px_count_all"])
        n += 1
    assert n > 100


def test_projected_model_bounds_the_amodal_mask(small_dataset: Path) -> None:
    mesh = trimesh.load(small_dataset / "models" / "obj_000001.ply", force="mesh")
    info = json.loads((small_dataset / "models" / "models_info.json").read_text())["1"]
    lo = np.array([info["min_x"], info["min_y"], info["min_z"]])
    size = np.array([info["size_x"], info["size_y"], info["size_z"]])
    corners = np.array([lo + size * [a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    for scene, im, gt_id, g, _info, cam in instances(small_dataset):
        amodal = read_mask(scene / "mask" / f"{im:06d}_{gt_id:06d}.png")
        if not amodal.any():
            continue
        k = np.array(cam["cam_K"]).reshape(3, 3)
        r, t = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"])
        uv_c, _ = cv2.projectPoints(corners, cv2.Rodrigues(r)[0], t, k, None)
        hull = cv2.convexHull(uv_c.reshape(-1, 2).astype(np.float32))
        ys, xs = np.nonzero(amodal)
        inside = [
            cv2.pointPolygonTest(hull, (float(u), float(v)), True)
            for u, v in zip(xs, ys, strict=True)
        ]
        assert min(inside) >= -1.0, "mask pixel more than 1 px outside the projected corners"
        # and tight: the vertices' extremes are the mask's extremes (when inside the image); a
        # sliver at a vertex may hold no pixel centre, hence 1.5 px
        uv_v, _ = cv2.projectPoints(np.asarray(mesh.vertices), cv2.Rodrigues(r)[0], t, k, None)
        uv_v = uv_v.reshape(-1, 2)
        if uv_v.min() > 1 and uv_v[:, 0].max() < 638 and uv_v[:, 1].max() < 478:
            assert abs(xs.min() - uv_v[:, 0].min()) < 1.5 and abs(xs.max() - uv_v[:, 0].max()) < 1.5
            assert abs(ys.min() - uv_v[:, 1].min()) < 1.5 and abs(ys.max() - uv_v[:, 1].max()) < 1.5


def test_depth_at_visible_pixels_is_the_object_surface(small_dataset: Path) -> None:
    """Cast the pixel rays at the posed model (trimesh) and compare with the depth image."""
    mesh = trimesh.load(small_dataset / "models" / "obj_000001.ply", force="mesh")
    rng = np.random.default_rng(0)
    checked = 0
    for scene, im, gt_id, g, info, cam in instances(small_dataset):
        if info["px_count_visib"] < 200 or rng.random() > 0.15:
            continue
        modal = read_mask(scene / "mask_visib" / f"{im:06d}_{gt_id:06d}.png")
        depth = (
            cv2.imread(str(scene / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
            * cam["depth_scale"]
        )
        ys, xs = np.nonzero(modal)
        pick = rng.choice(len(xs), size=min(40, len(xs)), replace=False)
        k = np.array(cam["cam_K"]).reshape(3, 3)
        rays = np.linalg.solve(
            k, np.stack([xs[pick], ys[pick], np.ones(len(pick))]).astype(float)
        ).T
        posed = mesh.copy()
        posed.apply_transform(_t(g))
        z_true = _first_hit_depth(np.asarray(posed.vertices)[np.asarray(posed.faces)], rays)
        assert np.isfinite(z_true).all(), "every visible pixel's ray must hit the object"
        z_img = depth[ys[pick], xs[pick]]
        assert np.abs(z_img - z_true).max() <= 1.0 + cam["depth_scale"], (scene, im, gt_id)
        checked += len(pick)
    assert checked > 200


def _first_hit_depth(tris: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """z of the first hit of rays from the origin on triangles (Moller-Trumbore), inf if none."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    p = np.cross(rays[:, None, :], e2[None])
    det = np.einsum("tk,rtk->rt", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = -v0[None]  # ray origin (0) minus v0
    u = np.einsum("rtk,rtk->rt", np.broadcast_to(s, p.shape), p) * inv
    q = np.cross(np.broadcast_to(s, p.shape), e1[None])
    v = np.einsum("rk,rtk->rt", rays, q) * inv
    t = np.einsum("tk,rtk->rt", e2, q) * inv
    hit = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9) & (t > 0)
    t = np.where(hit, t, np.inf).min(axis=1)
    return t * rays[:, 2]


def _t(g: dict) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = np.array(g["cam_R_m2c"]).reshape(3, 3)
    out[:3, 3] = g["cam_t_m2c"]
    return out


def test_imu_reading_agrees_with_camera_pose(small_dataset: Path) -> None:
    cfg = ImuConfig()
    per_axis = np.hypot(cfg.acc_noise_std, cfg.acc_bias_std)
    bound = 5 * np.sqrt(2) * per_axis / cfg.gravity  # 5 sigma of the direction error, radians
    angles = []
    for scene in scene_dirs(small_dataset / "test"):
        imu, cam = load(scene, "scene_imu"), load(scene, "scene_camera")
        assert sorted(imu) == sorted(cam)
        for im, rec in imu.items():
            assert set(rec) == {"acc", "gyro", "cam_R_i2c", "cam_t_i2c"}
            a = np.array(rec["acc"])
            up_cam = np.array(rec["cam_R_i2c"]).reshape(3, 3) @ (a / np.linalg.norm(a))
            world_up_in_cam = np.array(cam[im]["cam_R_w2c"]).reshape(3, 3) @ [0, 0, 1.0]
            angles.append(np.arccos(np.clip(up_cam @ world_up_in_cam, -1, 1)))
            assert 9.0 < np.linalg.norm(a) < 10.6
            assert np.linalg.norm(rec["cam_t_i2c"]) < 50  # mm
    assert max(angles) < bound
    assert max(angles) > 0  # the configured noise is there


def test_coco_files_load_and_match_the_visible_masks(small_dataset: Path) -> None:
    for scene in scene_dirs(small_dataset / "test"):
        coco = COCO(str(scene / "scene_gt_coco.json"))
        info = load(scene, "scene_gt_info")
        assert len(coco.getImgIds()) == 10
        for ann in coco.loadAnns(coco.getAnnIds()):
            mask = coco.annToMask(ann).astype(bool)
            png = read_mask(scene / "mask_visib" / f"{ann['image_id']:06d}_{ann['gt_id']:06d}.png")
            assert (mask == png).all()
            assert ann["area"] == mask.sum() > 0
            gi = info[str(ann["image_id"])][ann["gt_id"]]
            assert ann["bbox"] == gi["bbox_visib"] and ann["graspable"] == gi["graspable"]
        visible = sum(i["px_count_visib"] > 0 for v in info.values() for i in v)
        assert len(coco.getAnnIds()) == visible


def test_contact_sheet_written(small_dataset: Path) -> None:
    sheet = cv2.imread(str(small_dataset / "preview.png"))
    assert sheet is not None and sheet.shape[1] == 4 * 320
    green = (sheet[..., 1] > 200) & (sheet[..., 0] < 90) & (sheet[..., 2] < 90)
    assert green.sum() > 200  # graspable outlines are drawn


def _annotation_bytes(root: Path) -> dict[str, bytes]:
    out = {}
    for p in sorted((root / "test").rglob("*.json")):
        out[str(p.relative_to(root))] = p.read_bytes()
    for p in sorted((root / "test").rglob("mask*/*.png")):
        out[str(p.relative_to(root))] = p.read_bytes()
    return out


def test_deterministic_and_shards_partition_the_split(tmp_path: Path) -> None:
    a = _annotation_bytes(generate_cli(tmp_path / "a", images=4, views=2, seed=11))
    b = _annotation_bytes(generate_cli(tmp_path / "b", images=4, views=2, seed=11))
    assert a == b
    generate_cli(tmp_path / "s", "--shard", "0/2", images=4, views=2, seed=11)
    generate_cli(tmp_path / "s", "--shard", "1/2", images=4, views=2, seed=11)
    assert _annotation_bytes(tmp_path / "s") == a
    other = _annotation_bytes(generate_cli(tmp_path / "c", images=4, views=2, seed=12))
    assert other["test/000000/scene_gt.json"] != a["test/000000/scene_gt.json"]


def test_saved_scene_description_regenerates_the_scene(
    small_dataset: Path, tmp_path: Path, brick
) -> None:
    """scene_spec.json alone (no seed, no config) re-renders the same annotations."""
    from jenga_stream.dataset.generate import write_scene
    from jenga_stream.render.renderer import SceneRenderer
    from jenga_stream.scene import load_spec

    scene = scene_dirs(small_dataset / "test")[1]
    spec = load_spec(scene / "scene_spec.json")
    renderer = SceneRenderer(spec.intrinsics.width, spec.intrinsics.height)
    try:
        write_scene(renderer, brick, spec, tmp_path)
    finally:
        renderer.close()
    for name in ("scene_gt", "scene_gt_info", "scene_camera", "scene_imu", "scene_gt_coco"):
        assert (tmp_path / scene.name / f"{name}.json").read_bytes() == (
            scene / f"{name}.json"
        ).read_bytes()
