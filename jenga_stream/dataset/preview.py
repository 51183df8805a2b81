"""Contact sheet of a written split: graspable bricks outlined green, the others red.

Reads the files (not the generator's memory), so it shows what the labels on
disk mean. Outlines are the amodal masks of bricks with any visible pixel;
graspable ones are drawn thicker.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from jenga_stream.dataset.bop import load_json, scene_dirs

GRASPABLE_BGR = (60, 220, 60)
OTHER_BGR = (40, 40, 230)


def annotate(scene_dir: Path, im_id: int) -> np.ndarray:
    """One BGR image with its bricks outlined by graspability."""
    img = cv2.imread(str(scene_dir / "rgb" / f"{im_id:06d}.jpg"), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{scene_dir}/rgb/{im_id:06d}.jpg is missing or unreadable")
    infos = load_json(scene_dir / "scene_gt_info.json")[str(im_id)]
    order = sorted(range(len(infos)), key=lambda i: infos[i]["graspable"])  # graspable on top
    for gt_id in order:
        info = infos[gt_id]
        if info["px_count_visib"] == 0:
            continue
        path = scene_dir / "mask" / f"{im_id:06d}_{gt_id:06d}.png"
        mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise FileNotFoundError(f"{path} is missing or unreadable")
        contours, _ = cv2.findContours(
            (mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        grasp = bool(info["graspable"])
        cv2.drawContours(
            img, contours, -1, GRASPABLE_BGR if grasp else OTHER_BGR, 4 if grasp else 2
        )
    return img


def contact_sheet(
    split_dir: Path, *, count: int = 8, columns: int = 4, scale: float = 0.5
) -> np.ndarray:
    """Up to ``count`` images, one per scene first, tiled ``columns`` wide (BGR)."""
    scenes = scene_dirs(split_dir)[:count]
    if not scenes:
        raise FileNotFoundError(f"no complete scenes under {split_dir}")
    ranked = []
    for scene in scenes:
        ids = sorted(int(k) for k in load_json(scene / "scene_gt_info.json"))
        ranked += [(rank, scene, im_id) for rank, im_id in enumerate(ids)]
    picks = [(scene, im_id) for _, scene, im_id in sorted(ranked)[:count]]
    tiles = [
        cv2.resize(annotate(s, i), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        for s, i in picks
    ]
    for (scene, im_id), tile in zip(picks, tiles, strict=True):
        cv2.putText(
            tile,
            f"{scene.name}/{im_id:06d}",
            (6, 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    blank = np.zeros_like(tiles[0])
    while len(tiles) % columns:
        tiles.append(blank)
    rows = [np.concatenate(tiles[r : r + columns], axis=1) for r in range(0, len(tiles), columns)]
    return np.concatenate(rows, axis=0)


def write_contact_sheet(split_dir: Path, out_png: Path, *, count: int = 8) -> Path:
    sheet = contact_sheet(split_dir, count=count)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_png), sheet):
        raise OSError(f"could not write {out_png}")
    return out_png
