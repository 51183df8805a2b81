"""The shipped pose weights recover poses and masks on freshly rendered images."""

import threading
from pathlib import Path

import cv2
import numpy as np
import torch

from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.evaluation import errors
from jenga_stream.pose.infer import WEIGHTS, PoseEstimator
from jenga_stream.pose.samples import by_image, read_instances
from jenga_stream.runtime.choice import choose
from jenga_stream.weights_io import load_weights


def accuracy(est: PoseEstimator, data: Path, n: int = 60) -> tuple[float, float]:
    """(ADD-S < 0.1 d recall, mean mask IoU) on well visible bricks of the split."""
    model = errors.load_error_model(data / "models")
    insts = read_instances(data / "test", min_visib=0.8)
    insts = insts[:: max(1, len(insts) // n)][:n]
    ok, ious = [], []
    for inst in insts:
        rgb = load_rgb(inst.rgb_path)
        boxes = Detections(inst.box[None].astype(np.float32), np.ones(1, np.float32))
        out = est(rgb, inst.camera_matrix, boxes)
        g = inst.cam_from_obj
        e = errors.adds(
            model,
            out.cam_from_obj[:, :3, :3],
            out.cam_from_obj[:, :3, 3],
            g[None, :3, :3],
            g[None, :3, 3],
        )
        ok.append(bool(out.ok[0]) and float(e.ravel()[0]) < 0.1 * model.diameter)
        gt = cv2.imread(str(inst.mask_path), cv2.IMREAD_GRAYSCALE) > 0
        mask = out.masks.full(0)
        ious.append((gt & mask).sum() / max((gt | mask).sum(), 1))
    return float(np.mean(ok)), float(np.mean(ious))


def test_weights_ship_with_config_code_and_training_record() -> None:
    blob = load_weights(WEIGHTS, "pose", required=("code_centres",))  # weights_only=True
    assert WEIGHTS.stat().st_size < 8_000_000
    assert blob["code_centres"].shape == (2 ** blob["config"]["model"]["bits"], 3)
    meta = blob["meta"]
    assert meta["train_data"]["split"] == "train" and meta["train_data"]["images"] >= 1000
    assert meta["val_data"]["split"] == "val" and "object" in meta


def test_shipped_weights_recover_poses_an_untrained_network_cannot(small_dataset: Path) -> None:
    trained = PoseEstimator()
    adds_ok, iou = accuracy(trained, small_dataset)
    assert adds_ok >= 0.45
    assert iou >= 0.8
    untrained = PoseEstimator(runtime=choose("torch", "fp32"))  # the eager module itself runs
    torch.manual_seed(0)
    for p in untrained.model.parameters():
        torch.nn.init.normal_(p, std=0.05)
    bad_ok, bad_iou = accuracy(untrained, small_dataset, n=20)
    assert bad_ok < 0.2 and bad_iou < 0.6


def test_threaded_decoding_gives_the_serial_result(small_dataset: Path) -> None:
    images = by_image(read_instances(small_dataset / "test", min_visib=0.3))
    insts = max(images.values(), key=len)  # the most crowded image
    assert len(insts) >= 4
    rgb = load_rgb(insts[0].rgb_path)
    boxes = Detections(
        np.stack([i.box for i in insts]).astype(np.float32), np.ones(len(insts), np.float32)
    )
    serial = PoseEstimator(decode_threads=1)(rgb, insts[0].camera_matrix, boxes)
    with PoseEstimator(decode_threads=2) as est:
        threaded = est(rgb, insts[0].camera_matrix, boxes)
        threads = [t for t in threading.enumerate() if t.name.startswith("pose-decode")]
        assert len(threads) == 2
    assert not any(t.is_alive() for t in threads)  # closed with the block
    again = est(rgb, insts[0].camera_matrix, boxes)  # and it starts them again
    est.close()
    np.testing.assert_array_equal(again.cam_from_obj, threaded.cam_from_obj)
    np.testing.assert_array_equal(serial.cam_from_obj, threaded.cam_from_obj)
    assert serial.masks.windows == threaded.masks.windows
    np.testing.assert_array_equal(serial.masks.stack(), threaded.masks.stack())
    np.testing.assert_array_equal(serial.codes, threaded.codes)
    assert (serial.ok == threaded.ok).all() and (serial.n_inliers == threaded.n_inliers).all()
    assert (serial.masks.areas() > 0).all()  # every RoI got its own mask pasted


def test_batched_decoding_equals_decoding_each_roi_on_its_own(small_dataset: Path) -> None:
    """The estimator reads codes and builds correspondences for all RoIs at once; this is
    the per-RoI reading (every cell's bits, then the RoI's mask) it must reproduce."""
    from jenga_stream.pose.decoding import RoI, prefix_points, read_codes, solve_pnp
    from jenga_stream.pose.depth import AreaDepthConfig
    from jenga_stream.pose.soft import SoftRefineConfig

    images = by_image(read_instances(small_dataset / "test", min_visib=0.1))
    insts = max(images.values(), key=len)
    rgb, k = load_rgb(insts[0].rgb_path), insts[0].camera_matrix
    boxes = np.stack([i.box for i in insts]).astype(np.float32)
    est = PoseEstimator(  # the RANSAC stage alone (tests/pose/test_pose_soft.py: the rest)
        decode_threads=1,
        area_depth=AreaDepthConfig(enabled=False),
        soft_refine=SoftRefineConfig(enabled=False),
    )
    got = est(rgb, k, Detections(boxes, np.ones(len(boxes), np.float32)))
    rois = [RoI.around(b) for b in boxes]
    _, bit_logits, region = est.logits(rgb, rois)
    n = est.config.model.output_size
    for i, roi in enumerate(rois):
        codes, depth = read_codes(bit_logits[i], est.bit_margin)  # every cell of the map
        sel = region[i] > 0.5
        np.testing.assert_array_equal(got.codes[i], np.where(sel, codes, -1))
        use = sel & (depth >= est.min_bits)
        want = solve_pnp(
            roi.cell_centres(n)[use],
            prefix_points(codes[use], depth[use], est.level_centres),
            k,
            max_points=est.max_points,
            reprojection_px=est.reprojection_px,
            refine_iterations=est.refine_iterations,
        )
        np.testing.assert_array_equal(got.cam_from_obj[i], want.cam_from_obj)
        assert got.n_inliers[i] == want.n_inliers and got.ok[i] == want.ok
    assert got.ok.sum() >= len(rois) // 2  # a real test: most RoIs solve
