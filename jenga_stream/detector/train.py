"""Train the detector: in-RAM images, on-the-fly augmentation, bf16 autocast, resumable.

Files (for ``--out PATH``, e.g. ``jenga_stream/weights/detector.pt``):
    PATH                best weights by val AP (state dict + config + metadata)
    PATH.json           the same metadata, human-readable
    PATH.ckpt           last checkpoint (model, optimiser, epoch) - resume point
    PATH.log.jsonl      one line per epoch: losses, val metrics, seconds

After the last epoch the best weights get their operating threshold, chosen on all the
val images (:func:`choose_operating_threshold`); running the command again on a
finished checkpoint redoes only that step.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from jenga_stream.detections import Detections
from jenga_stream.detector.anchors import ensure_anchor_cache
from jenga_stream.detector.config import DetectorConfig
from jenga_stream.detector.data import ImageBoxes, augment, load_rgb, read_split, resize_for_network
from jenga_stream.detector.ema import WeightAverage
from jenga_stream.detector.evaluate import coco_scores
from jenga_stream.detector.losses import focal_loss, giou_loss
from jenga_stream.detector.model import CenterNet
from jenga_stream.detector.postprocess import decode
from jenga_stream.detector.targets import make_targets
from jenga_stream.runtime.cpu import train_bf16, train_machine
from jenga_stream.stats import wilson_lower_bound
from jenga_stream.weights_io import init_record, load_weights, save_weights, split_record


class Samples(torch.utils.data.Dataset):
    """Augmented samples; sample i of epoch e is drawn from rng (seed, e, i): reproducible
    whatever the number of loader workers."""

    def __init__(
        self, images: list[np.ndarray], items: list[ImageBoxes], cfg: DetectorConfig
    ) -> None:
        self.images, self.items, self.cfg, self.epoch = images, items, cfg, 0

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> tuple[np.ndarray, Any]:
        m = self.cfg.model
        rng = np.random.default_rng([self.cfg.train.seed, self.epoch, i])
        img, boxes, ignore, anchors = augment(rng, self.images[i], self.items[i], m, self.cfg.train)
        t = self.cfg.train
        return img, make_targets(
            boxes,
            ignore,
            t.crop_width // m.stride,
            t.crop_height // m.stride,
            m.stride,
            anchors if t.anchor == "visible" else None,
        )


#: The operating threshold: the highest detector score at which the graspable recall on
#: all the val images (visible fraction >= min_visib, IoU >= 0.5) reaches this with 95%
#: confidence (its Wilson lower bound over the val bricks: the recall alone on 200 images
#: put the threshold where the recall just touched the target). A missed top
#: brick is a lost pick; a false box only costs a pose RoI, and the selection's filters
#: reject it. Lower thresholds are tried down to the last of the grid.
OPERATING_RECALL = 0.98
THRESHOLD_GRID = (0.5, 0.45, 0.4, 0.35, 0.3, 0.25, 0.2, 0.15, 0.1)


def choose_operating_threshold(
    detect: Any, items: list[ImageBoxes], min_visib: float
) -> tuple[float, dict[str, float], dict[str, float]]:
    """(threshold, graspable recall and its lower bound at each grid threshold) on
    ``items``."""
    from jenga_stream.detector.evaluate import graspable_recall

    dets = [detect(it) for it in items]
    recall: dict[str, float] = {}
    bound: dict[str, float] = {}
    for th in THRESHOLD_GRID:
        m = t = 0
        for d, it in zip(dets, items, strict=True):
            a, b = graspable_recall(d, it, th, min_visib)
            m, t = m + a, t + b
        recall[f"{th:.2f}"] = m / t if t else 0.0
        bound[f"{th:.2f}"] = wilson_lower_bound(recall[f"{th:.2f}"], t)
    reaching = [th for th in THRESHOLD_GRID if bound[f"{th:.2f}"] >= OPERATING_RECALL]
    return (reaching[0] if reaching else THRESHOLD_GRID[-1]), recall, bound


def _worker_init(_: int) -> None:
    import cv2

    cv2.setNumThreads(1)  # the loader worker shares 2 cores with the training threads


def _collate(samples: list[tuple[np.ndarray, Any]]) -> dict[str, torch.Tensor]:
    xs, heat, weight, rows = [], [], [], []
    for b, (img, t) in enumerate(samples):
        xs.append(torch.from_numpy(img).permute(2, 0, 1))
        heat.append(torch.from_numpy(t.heatmap))
        weight.append(torch.from_numpy(t.weight))
        for k in range(len(t.index)):
            rows.append((b, t.index[k], *t.size[k], *t.offset[k]))
    reg = torch.tensor(rows, dtype=torch.float32).reshape(-1, 6)
    return {
        "x": torch.stack(xs).float().div_(255.0).contiguous(memory_format=torch.channels_last),
        "heat": torch.stack(heat),
        "weight": torch.stack(weight),
        "reg": reg,
    }


def _loss(
    out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], cfg: DetectorConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    hm = focal_loss(out["heatmap"].float(), batch["heat"], batch["weight"])
    reg = batch["reg"]
    b, cell = reg[:, 0].long(), reg[:, 1].long()
    n = max(len(reg), 1)
    size = out["size"].float().flatten(2)[b, :, cell]
    offset = out["offset"].float().flatten(2)[b, :, cell]
    l_size = F.l1_loss(size, reg[:, 2:4], reduction="sum") / n
    l_off = F.l1_loss(offset, reg[:, 4:6], reduction="sum") / n
    total = hm + cfg.train.wh_weight * l_size + cfg.train.offset_weight * l_off
    parts = {"heatmap": hm.item(), "size": l_size.item(), "offset": l_off.item()}
    if cfg.train.giou_weight > 0:
        l_giou = giou_loss(offset, size, reg[:, 4:6], reg[:, 2:4]) / n
        total = total + cfg.train.giou_weight * l_giou
        parts["giou"] = l_giou.item()
    return total, parts


def _lr(step: int, total: int, cfg: DetectorConfig) -> float:
    t = cfg.train
    if step < t.warmup_steps:
        return t.lr * (step + 1) / t.warmup_steps
    progress = (step - t.warmup_steps) / max(1, total - t.warmup_steps)
    return t.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def _val_detector(
    model: CenterNet,
    images: list[np.ndarray],
    items: list[ImageBoxes],
    cfg: DetectorConfig,
    size: tuple[int, int] | None = None,
) -> Any:
    """The decoded boxes of a val image (min score 0.05, at most ``MAX_DETECTIONS``), as
    the evaluation sees them; frames resized to ``size`` (default: the training input
    size)."""
    size = size or (cfg.model.input_width, cfg.model.input_height)
    lookup = {it.key: img for it, img in zip(items, images, strict=True)}

    @torch.inference_mode()
    def detect(item: ImageBoxes) -> Detections:
        net, sx, sy = resize_for_network(lookup[item.key], size, cfg.infer.resize)
        x = torch.from_numpy(net).permute(2, 0, 1).float().div(255.0)[None]
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=train_bf16(cfg.train.bf16)):
            o = model(x.contiguous(memory_format=torch.channels_last))
        o = {k: v[0].float().numpy() for k, v in o.items()}
        return decode(
            o["heatmap"], o["size"], o["offset"], stride=cfg.model.stride, scale_x=sx, scale_y=sy
        )

    return detect


def _validate(
    model: CenterNet, images: list[np.ndarray], items: list[ImageBoxes], cfg: DetectorConfig
) -> dict[str, Any]:
    model.eval()
    detect = _val_detector(model, images, items, cfg)
    scores = coco_scores(detect, items, min_visib=cfg.train.min_visib)
    model.train()
    return scores


def _set_operating_threshold(
    out: Path, images: list[np.ndarray], items: list[ImageBoxes], cfg: DetectorConfig
) -> float:
    """Choose the best weights' operating threshold on the val images (all of them), at
    the inference size, and write it, with the val metrics on those images and the
    inference size, into them."""
    blob = load_weights(out, "detector")
    model = CenterNet(cfg.model)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    run = _val_detector(model, images, items, cfg, cfg.input_size)
    dets = {it.key: run(it) for it in items}  # once: the choice and the metrics share them

    def detect(item: ImageBoxes) -> Detections:
        return dets[item.key]

    threshold, recall, bound = choose_operating_threshold(detect, items, cfg.train.min_visib)
    meta = dict(blob["meta"])
    meta["score_threshold"] = threshold
    meta["operating_threshold"] = {
        "rule": "highest score whose val graspable recall has a 95% Wilson lower bound "
        f">= {OPERATING_RECALL}",
        "val_images": len(items),
        "graspable_recall_by_threshold": recall,
        "lower_bound_by_threshold": bound,
    }
    meta["val"] = coco_scores(
        detect, items, min_visib=cfg.train.min_visib, score_threshold=threshold
    )
    save_weights(out, model, cfg.to_dict(), meta)
    return threshold


def train_detector(
    data: Path,
    out: Path,
    cfg: DetectorConfig | None = None,
    *,
    progress: bool = True,
    max_train_images: int | None = None,
    init: Path | None = None,
    loader_workers: int = 1,
) -> dict[str, Any]:
    """Train (or resume) to ``out``. ``init``: start from these detector weights instead
    of random ones (fine-tuning; same model config), recorded in the weights' meta.
    ``loader_workers``: augmenting processes (0: in this one; the samples are the same)."""
    cfg = cfg or DetectorConfig()
    torch.manual_seed(cfg.train.seed)
    import cv2

    cv2.setNumThreads(0)  # OpenCV's thread pool deadlocks forked loader workers
    ckpt_path, log_path = (
        out.with_suffix(out.suffix + ".ckpt"),
        out.with_suffix(out.suffix + ".log.jsonl"),
    )
    visible = cfg.train.anchor == "visible"
    init_blob, init_rec = None, None
    if init is not None:  # checked before minutes of image loading
        init_blob = load_weights(init, "detector")
        init_rec = init_record(init, init_blob)
        if DetectorConfig.from_dict(init_blob["config"]).model != cfg.model:
            raise ValueError(f"{init} has another model config; it cannot start this training")
    if visible and (written := ensure_anchor_cache(data / "train")):
        print(f"anchor points cached for {written} train scenes (from mask_visib)")
    items = read_split(data / "train", limit=max_train_images, anchors=visible)
    all_val = read_split(data / "val")  # the threshold uses them all, each epoch the first
    if not items or not all_val:
        raise FileNotFoundError(f"{data} needs train and val splits (jenga-stream generate)")
    images = [load_rgb(it.path) for it in _progress(items, progress, "load train")]
    all_val_images = [load_rgb(it.path) for it in all_val]
    val_items = all_val[: cfg.train.val_images]
    val_images = all_val_images[: cfg.train.val_images]
    model = CenterNet(cfg.model).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(
        model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay
    )
    steps_per_epoch = len(items) // cfg.train.batch_size
    total = steps_per_epoch * cfg.train.epochs
    epoch, step, best = 0, 0, -1.0
    ema_state = None
    if ckpt_path.is_file():
        state = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        # older ones lack new keys; the inference size is chosen after training
        if DetectorConfig.from_dict(state["config"]).trained_part() != cfg.trained_part():
            raise ValueError(
                f"{ckpt_path} was made with another config; delete it or use another --out"
            )
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        epoch, step, best = int(state["epoch"]), int(state["step"]), float(state["best"])
        init_rec = state.get("init")
        ema_state = state.get("ema")
        print(f"resuming from {ckpt_path} at epoch {epoch}" + (" (--init ignored)" if init else ""))
    elif init_blob is not None and init_rec is not None:
        model.load_state_dict(init_blob["state_dict"])
        print(f"starting from {init} ({init_rec['id']})")
    # the moving average starts from the weights training starts from (resumed: its own)
    ema = WeightAverage(model, cfg.train.ema_decay) if cfg.train.ema_decay > 0 else None
    if ema is not None and ema_state is not None:
        ema.load_state_dict(ema_state)
    shipped = model if ema is None else ema.module  # validated, selected and written
    out.parent.mkdir(parents=True, exist_ok=True)
    model.train()
    samples = Samples(images, items, cfg)
    while epoch < cfg.train.epochs:
        samples.epoch = epoch
        gen = torch.Generator().manual_seed(cfg.train.seed * 1000 + epoch)
        loader = torch.utils.data.DataLoader(
            samples,
            batch_size=cfg.train.batch_size,
            shuffle=True,
            drop_last=True,
            generator=gen,
            collate_fn=_collate,
            num_workers=loader_workers,
            prefetch_factor=4 if loader_workers else None,
            worker_init_fn=_worker_init if loader_workers else None,
        )
        start, sums, count = time.perf_counter(), {"loss": 0.0}, 0
        bar = _bar(steps_per_epoch, progress, f"epoch {epoch + 1}/{cfg.train.epochs}")
        for batch in loader:
            for g in opt.param_groups:
                g["lr"] = _lr(step, total, cfg)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=train_bf16(cfg.train.bf16)):
                outputs = model(batch["x"])
            loss, parts = _loss(outputs, batch, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            if ema is not None:
                ema.update(model, step)
            count += 1
            sums["loss"] += loss.item()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{sums['loss'] / count:.3f}")
        if bar is not None:
            bar.close()
        epoch += 1
        val = _validate(shipped, val_images, val_items, cfg)
        record = {
            "epoch": epoch,
            "step": step,
            "lr": _lr(step, total, cfg),
            **{k: v / max(count, 1) for k, v in sums.items()},
            "val": val,
            "seconds": time.perf_counter() - start,
        }
        with log_path.open("a") as fh:
            fh.write(json.dumps(record) + "\n")
        print(
            f"epoch {epoch}: loss {record['loss']:.3f} val AP {val['ap']:.3f} "
            f"AP50 {val['ap50']:.3f} recall50_graspable {val['recall50_graspable']:.3f} "
            f"({record['seconds']:.0f} s)"
        )
        if val["ap"] > best:
            best = float(val["ap"])
            meta = {
                "epoch": epoch,
                "val": val,
                "train_data": split_record(data / "train", len(items)),
                "val_data": split_record(data / "val", len(val_items)),
                "score_threshold": 0.3,
                "trained_with": "jenga-stream train detector",
                **train_machine(cfg.train.bf16),
            }
            if init_rec is not None:
                meta["init"] = init_rec
            save_weights(out, shipped, cfg.to_dict(), meta)
        torch.save(
            {
                "model": model.state_dict(),
                "optim": opt.state_dict(),
                "epoch": epoch,
                "step": step,
                "best": best,
                "config": cfg.to_dict(),
                **({"ema": ema.state_dict()} if ema is not None else {}),
                **({"init": init_rec} if init_rec is not None else {}),
            },
            ckpt_path,
        )
    threshold = _set_operating_threshold(out, all_val_images, all_val, cfg)
    print(
        f"operating threshold {threshold:.2f} (val graspable recall >= {OPERATING_RECALL}, "
        "95% lower bound)"
    )
    return {"best_val_ap": best, "weights": str(out), "score_threshold": threshold}


def _bar(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", leave=False)


def _progress(items: list[ImageBoxes], enabled: bool, desc: str) -> Any:
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="img", leave=False)


def with_epochs(cfg: DetectorConfig, epochs: int) -> DetectorConfig:
    return replace(cfg, train=replace(cfg.train, epochs=epochs))
