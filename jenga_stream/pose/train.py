"""Train the RoI pose network: visible-mask BCE + hierarchically weighted bit BCE.

Hierarchical weights (ZebraPose): bit i's loss is weighted by
exp(sigma * min(e_i, 0.5 - e_i)), e_i its running error rate, so training
concentrates on the bits being learnt now (coarse first). Files for
``--out PATH``: PATH (best weights by val bit accuracy + the surface code),
PATH.json, PATH.ckpt (resume), PATH.log.jsonl.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from jenga_stream.dataset.bop import load_json
from jenga_stream.detector.data import load_rgb
from jenga_stream.objects import model_from_source
from jenga_stream.pose.config import PoseConfig
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.model import RoiUNet
from jenga_stream.pose.raycast import ConvexShape
from jenga_stream.pose.samples import Instance, read_instances, training_sample
from jenga_stream.weights_io import save_weights, split_record


class PoseSamples(torch.utils.data.Dataset):
    def __init__(
        self,
        instances: list[Instance],
        images: dict[tuple[int, int], np.ndarray],
        code: SurfaceCode,
        shape: ConvexShape,
        symmetries: np.ndarray,
        cfg: PoseConfig,
    ) -> None:
        self.instances, self.images, self.code, self.shape = instances, images, code, shape
        self.symmetries, self.cfg, self.epoch = symmetries, cfg, 0

    def __len__(self) -> int:
        return len(self.instances)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        inst = self.instances[i]
        rng = np.random.default_rng([self.cfg.train.seed, self.epoch, i])
        img, visible, codes, valid = training_sample(
            rng,
            inst,
            self.images[inst.key],
            self.code,
            self.shape,
            self.symmetries,
            self.cfg.model,
            self.cfg.train,
        )
        bits = torch.from_numpy(self.code.to_bits(codes)).permute(2, 0, 1).float()
        return (
            torch.from_numpy(img).permute(2, 0, 1).float().div_(255.0),
            torch.from_numpy(visible).float()[None],
            bits,
            torch.from_numpy(valid).float()[None],
        )


def losses(
    logits: torch.Tensor,
    visible: torch.Tensor,
    bits: torch.Tensor,
    valid: torch.Tensor,
    bit_weights: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mask loss, weighted bit loss, per-bit error rate on valid cells)."""
    logits = logits.float()
    mask_loss = F.binary_cross_entropy_with_logits(logits[:, :1], visible)
    n = valid.sum().clamp(min=1.0)
    per_bit = (
        F.binary_cross_entropy_with_logits(logits[:, 1:], bits, reduction="none") * valid
    ).sum(dim=(0, 2, 3)) / n
    err = (((logits[:, 1:] > 0).float() != bits).float() * valid).sum(dim=(0, 2, 3)) / n
    return mask_loss, (per_bit * bit_weights).sum() / bit_weights.sum(), err.detach()


def _without_epochs(config: dict[str, Any]) -> dict[str, Any]:
    return {**config, "train": {k: v for k, v in config["train"].items() if k != "epochs"}}


def hierarchical_weights(err: torch.Tensor, sigma: float) -> torch.Tensor:
    return torch.exp(sigma * torch.minimum(err, 0.5 - err))


def build_code(
    object_source: dict[str, Any], bits: int, per_code: int, seed: int = 0
) -> SurfaceCode:
    model = model_from_source(object_source)
    return SurfaceCode.build(model.sample_surface(per_code * 2**bits, seed=seed), bits, seed=seed)


def train_pose(
    data: Path,
    out: Path,
    cfg: PoseConfig | None = None,
    *,
    max_instances: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    import cv2

    cv2.setNumThreads(0)  # fork-safe loader workers
    cfg = cfg or PoseConfig()
    torch.manual_seed(cfg.train.seed)
    source = load_json(data / "models" / "model_source.json")
    source = {k: v for k, v in source.items() if k != "name"}
    obj = model_from_source(source)
    symmetries = np.stack(obj.symmetries)
    shape = ConvexShape.from_mesh(obj.mesh)
    code = build_code(source, cfg.model.bits, cfg.model.samples_per_code)
    train_inst = read_instances(data / "train", min_visib=cfg.train.min_visib, limit=max_instances)
    val_inst = read_instances(data / "val", min_visib=0.5, limit=cfg.train.val_instances)
    if not train_inst or not val_inst:
        raise FileNotFoundError(f"{data} needs train and val splits (jenga-stream generate)")
    keys = sorted({i.key for i in train_inst} | {i.key for i in val_inst})
    paths = {i.key: i.rgb_path for i in train_inst + val_inst}
    images = {k: load_rgb(paths[k]) for k in keys}
    model = RoiUNet(cfg.model).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(
        model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay
    )
    per_epoch = min(cfg.train.samples_per_epoch, len(train_inst))
    steps_per_epoch = per_epoch // cfg.train.batch_size
    total = steps_per_epoch * cfg.train.epochs
    ckpt, log = out.with_suffix(out.suffix + ".ckpt"), out.with_suffix(out.suffix + ".log.jsonl")
    epoch, step, best = 0, 0, -1.0
    err_ema = torch.full((cfg.model.bits,), 0.25)
    history: list[dict[str, int]] = []
    if ckpt.is_file():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        if _without_epochs(state["config"]) != _without_epochs(cfg.to_dict()):
            raise ValueError(f"{ckpt} was made with another config; delete it or use another --out")
        # only the schedule's length may change on resume (shortened to fit a session):
        # the cosine then continues from the same step over the new total; recorded
        history = list(state.get("epochs_history", []))
        old_epochs = int(state["config"]["train"]["epochs"])
        if old_epochs != cfg.train.epochs:
            history.append(
                {"at_epoch": int(state["epoch"]), "from": old_epochs, "to": cfg.train.epochs}
            )
            print(f"schedule: {old_epochs} -> {cfg.train.epochs} epochs at epoch {state['epoch']}")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        epoch, step, best, err_ema = (
            int(state["epoch"]),
            int(state["step"]),
            float(state["best"]),
            state["err"],
        )
        print(f"resuming from {ckpt} at epoch {epoch}")
    out.parent.mkdir(parents=True, exist_ok=True)
    samples = PoseSamples(train_inst, images, code, shape, symmetries, cfg)
    val_samples = PoseSamples(val_inst, images, code, shape, symmetries, cfg)
    while epoch < cfg.train.epochs:
        samples.epoch = epoch
        loader = torch.utils.data.DataLoader(
            samples,
            batch_size=cfg.train.batch_size,
            sampler=torch.utils.data.RandomSampler(
                samples,
                num_samples=per_epoch,
                generator=torch.Generator().manual_seed(cfg.train.seed * 1000 + epoch),
            ),
            drop_last=True,
            num_workers=1,
            prefetch_factor=4,
        )
        model.train()
        start, sums, count = time.perf_counter(), {"mask": 0.0, "bits": 0.0}, 0
        for x, visible, bits, valid in loader:
            lr_scale = min(1.0, (step + 1) / cfg.train.warmup_steps)
            lr_scale *= 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(step / max(total, 1), 1.0)))
            for g in opt.param_groups:
                g["lr"] = cfg.train.lr * lr_scale
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.train.bf16):
                logits = model(x.contiguous(memory_format=torch.channels_last))
            w = hierarchical_weights(err_ema, cfg.train.hier_sigma)
            l_mask, l_bits, err = losses(logits, visible, bits, valid, w)
            loss = cfg.train.mask_weight * l_mask + l_bits
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            err_ema = 0.95 * err_ema + 0.05 * err
            step, count = step + 1, count + 1
            sums["mask"] += l_mask.item()
            sums["bits"] += l_bits.item()
            if progress and count % 50 == 0:
                print(
                    f"  epoch {epoch + 1} step {count}/{steps_per_epoch} "
                    f"mask {sums['mask'] / count:.3f} bits {sums['bits'] / count:.3f}",
                    flush=True,
                )
        epoch += 1
        val = validate(model, val_samples, cfg)
        record = {
            "epoch": epoch,
            "step": step,
            **{k: v / max(count, 1) for k, v in sums.items()},
            "bit_error_ema": err_ema.tolist(),
            "val": val,
            "seconds": time.perf_counter() - start,
        }
        with log.open("a") as fh:
            fh.write(json.dumps(record) + "\n")
        print(
            f"epoch {epoch}: mask {record['mask']:.3f} bits {record['bits']:.3f} val mask IoU "
            f"{val['mask_iou']:.3f} bit acc {val['bit_accuracy_top8']:.3f}",
            flush=True,
        )
        score = val["mask_iou"] + val["bit_accuracy_top8"]
        if score > best:
            best = score
            meta = {
                "epoch": epoch,
                "val": val,
                "object": source,
                "train_data": split_record(data / "train", len(train_inst)),
                "val_data": split_record(data / "val", len(val_inst)),
                "epochs_history": history,
            }
            centres = torch.from_numpy(code.centres.astype(np.float32))
            save_weights(out, model, cfg.to_dict(), meta, code_centres=centres)
        torch.save(
            {
                "model": model.state_dict(),
                "optim": opt.state_dict(),
                "epoch": epoch,
                "step": step,
                "best": best,
                "err": err_ema,
                "config": cfg.to_dict(),
                "epochs_history": history,
            },
            ckpt,
        )
    return {"best": best, "weights": str(out)}


@torch.inference_mode()
def validate(model: RoiUNet, samples: PoseSamples, cfg: PoseConfig) -> dict[str, float]:
    """Mask IoU and accuracy of the 8 most significant bits on val crops (fixed jitter)."""
    model.eval()
    inter = union = 0.0
    correct = cells = 0.0
    for start in range(0, len(samples), 64):
        batch = [samples[i] for i in range(start, min(start + 64, len(samples)))]
        x = torch.stack([b[0] for b in batch])
        visible = torch.stack([b[1] for b in batch])
        bits = torch.stack([b[2] for b in batch])
        valid = torch.stack([b[3] for b in batch])
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.train.bf16):
            logits = model(x.contiguous(memory_format=torch.channels_last)).float()
        pred = logits[:, :1] > 0
        inter += float((pred & (visible > 0)).sum())
        union += float((pred | (visible > 0)).sum())
        ok = ((logits[:, 1:9] > 0).float() == bits[:, :8]).float() * valid
        correct += float(ok.sum())
        cells += float(valid.sum()) * 8
    model.train()
    return {"mask_iou": inter / max(union, 1.0), "bit_accuracy_top8": correct / max(cells, 1.0)}
