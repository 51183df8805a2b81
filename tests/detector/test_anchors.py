"""Anchor points: where a brick's heatmap peak is trained (detector/anchors.py)."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from jenga_stream.dataset.bop import load_json
from jenga_stream.detector.anchors import CACHE, ensure_anchor_cache, visible_anchor
from jenga_stream.detector.config import DetectorConfig, ModelConfig, TrainConfig
from jenga_stream.detector.data import ImageBoxes, augment, read_split
from jenga_stream.detector.postprocess import decode
from jenga_stream.detector.targets import make_targets


def test_the_centre_stays_when_on_the_brick_and_moves_to_the_nearest_visible_pixel() -> None:
    mask = np.zeros((40, 60), bool)
    mask[10:30, 5:55] = True
    assert visible_anchor(mask, (5, 10, 50, 20)) is None  # centre (30, 20) is on the mask
    # seen in two pieces either side of an occluder over columns 20..39
    mask[:, 20:40] = False
    x, y = visible_anchor(mask, (5, 10, 50, 20))
    assert (x, y) == (19.5, 19.5) or (x, y) == (40.5, 19.5)  # the nearest visible pixel
    assert mask[int(y), int(x)]
    assert visible_anchor(np.zeros((4, 4), bool), (0, 0, 4, 4)) is None


def test_targets_at_anchors_decode_back_to_the_boxes() -> None:
    boxes = np.array([[10.3, 20.7, 60.2, 45.9], [100, 100, 180, 150]], np.float32)
    anchors = np.array([[14.0, 40.0], [np.nan, np.nan]], np.float32)  # first off-centre
    gw, gh, stride = 96, 72, 4
    t = make_targets(boxes, np.zeros((0, 4)), gw, gh, stride, anchors)
    peaks = sorted(divmod(int(i), gw) for i in t.index)
    assert (10, 3) in peaks  # the anchor's cell (row 40 / 4, col 14 / 4), not the centre's
    assert (31, 35) in peaks  # the second box keeps its centre cell
    k = [divmod(int(i), gw) for i in t.index].index((10, 3))
    assert t.offset[k] == pytest.approx([(10.3 + 60.2) / 8 - 3, (20.7 + 45.9) / 8 - 10])
    p = np.clip(t.heatmap, 1e-6, 1 - 1e-6)
    size = np.zeros((2, gh, gw), np.float32)
    off = np.zeros((2, gh, gw), np.float32)
    for k, i in enumerate(t.index):
        r, c = divmod(int(i), gw)
        size[:, r, c], off[:, r, c] = t.size[k], t.offset[k]
    d = decode(np.log(p / (1 - p)), size, off, stride=stride, scale_x=1, scale_y=1, min_score=0.5)
    order = np.argsort(d.xyxy[:, 0])
    assert np.allclose(d.xyxy[order], boxes, atol=1e-3)


def _item(anchors: np.ndarray) -> ImageBoxes:
    return ImageBoxes(
        (0, 0),
        Path("unused.jpg"),
        np.array([[200, 100, 400, 300], [10, 10, 50, 50]], np.float32),
        np.array([0.5, 0.9], np.float32),
        np.array([True, False]),
        anchors,
    )


def test_anchors_move_with_the_crop_and_the_flip() -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    model = ModelConfig()
    train = TrainConfig(scale_range=(1.0, 1.0), p_flip=1.0, crop_width=512, crop_height=384)
    item = _item(np.array([[210.0, 290.0], [np.nan, np.nan]], np.float32))
    _, boxes, _, anchors = augment(np.random.default_rng(0), rgb, item, model, train)
    k = 512 / 640  # the frame scaled as for inference; the whole frame fits: no shift
    assert boxes[0] == pytest.approx([512 - 400 * k, 100 * k, 512 - 200 * k, 300 * k], abs=1e-3)
    assert anchors[0] == pytest.approx([512 - 210 * k, 290 * k], abs=1e-3)
    assert np.isnan(anchors[1]).all()  # the centre stays the centre
    # an anchor that leaves its (cropped) box falls back to the centre
    train = TrainConfig(scale_range=(1.0, 1.0), p_flip=0.0, crop_width=512, crop_height=384)
    item = _item(np.array([[500.0, 290.0], [np.nan, np.nan]], np.float32))
    _, _, _, anchors = augment(np.random.default_rng(0), rgb, item, model, train)
    assert np.isnan(anchors[0]).all()


def _copy_split(small_dataset: Path, tmp_path: Path) -> Path:
    """A private copy of the rendered split: the cache is written into the dataset."""
    split = tmp_path / "test"
    shutil.copytree(small_dataset / "test", split)
    for cache in split.glob(f"*/{CACHE}"):
        cache.unlink()
    return split


def test_the_cache_of_a_rendered_split_matches_its_masks(
    small_dataset: Path, tmp_path: Path
) -> None:
    split = _copy_split(small_dataset, tmp_path)
    assert ensure_anchor_cache(split, workers=2) >= 1
    assert all((s / CACHE).is_file() for s in split.iterdir() if s.is_dir())
    assert ensure_anchor_cache(split, workers=1) == 0  # written once
    items = read_split(split, anchors=True)
    plain = read_split(split)
    assert [i.key for i in items] == [i.key for i in plain]
    n_off = 0
    for it in items:
        assert it.anchors is not None and it.anchors.shape == (len(it.boxes), 2)
        scene = split / f"{it.key[0]:06d}"
        info = load_json(scene / "scene_gt_info.json")[str(it.key[1])]
        shown = [k for k, i in enumerate(info) if i["px_count_visib"] > 0]
        for j in np.flatnonzero(~np.isnan(it.anchors[:, 0])):
            n_off += 1
            x, y = it.anchors[j]
            assert it.boxes[j, 0] <= x <= it.boxes[j, 2] and it.boxes[j, 1] <= y <= it.boxes[j, 3]
            # the anchor is on this brick's own visible mask (the mask file of the same k)
            name = f"{it.key[1]:06d}_{shown[j]:06d}.png"
            mask = cv2.imread(str(scene / "mask_visib" / name), cv2.IMREAD_GRAYSCALE)
            assert mask[int(y), int(x)] > 0
    assert n_off > 0  # a stacked scene has bricks whose box centre is on another brick


def test_old_weights_read_as_centre_anchors() -> None:
    cfg = DetectorConfig().to_dict()
    del cfg["train"]["anchor"]
    assert DetectorConfig.from_dict(cfg).train.anchor == "centre"
    assert DetectorConfig().train.anchor == "visible"


def test_fine_tuning_options_are_checked_before_any_work(tmp_path: Path, capsys) -> None:
    from jenga_stream.cli import main

    base = ["train", "detector", "--data", str(tmp_path), "--out", str(tmp_path / "d.pt")]
    assert main([*base, "--lr", "-1"]) == 2
    assert "--lr must be positive" in capsys.readouterr().err
    assert main([*base, "--init", str(tmp_path / "none.pt")]) == 2
    assert "none.pt do not exist" in capsys.readouterr().err
    from jenga_stream.detector.model import CenterNet
    from jenga_stream.weights_io import save_weights

    other = DetectorConfig(ModelConfig(neck=32))
    save_weights(tmp_path / "other.pt", CenterNet(other.model), other.to_dict(), {})
    assert main([*base, "--init", str(tmp_path / "other.pt")]) == 2
    assert "another model config" in capsys.readouterr().err
    assert not (tmp_path / "d.pt").exists()


def test_a_regenerated_scene_gets_fresh_anchors(small_dataset: Path, tmp_path: Path) -> None:
    split = _copy_split(small_dataset, tmp_path)
    for extra in sorted(p for p in split.iterdir() if p.is_dir())[1:]:
        shutil.rmtree(extra)  # one scene is enough
    scene = next(split.iterdir())
    assert ensure_anchor_cache(split, workers=1) == 1
    info = json.loads((scene / "scene_gt_info.json").read_text())
    first = min(info, key=int)  # read_split's first image
    info[first] = info[first][:1]  # the scene's ground truth changes: one brick left
    (scene / "scene_gt_info.json").write_text(json.dumps(info))
    with pytest.raises(FileNotFoundError, match="out of date"):
        read_split(split, anchors=True)
    assert ensure_anchor_cache(split, workers=1) == 1
    items = read_split(split, anchors=True)
    assert items[0].key[1] == int(first)
    assert len(items[0].anchors) == len(items[0].boxes) == 1
