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
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from jenga_stream.dataset.bop import load_json
from jenga_stream.detector.data import load_rgb
from jenga_stream.objects import model_from_source
from jenga_stream.pose.config import PoseConfig
from jenga_stream.pose.encoding import SurfaceCode, pack_orientation, unpack_orientation
from jenga_stream.pose.model import RoiUNet
from jenga_stream.pose.raycast import ConvexShape
from jenga_stream.pose.samples import Instance, read_instances, training_sample
from jenga_stream.runtime.cpu import train_bf16, train_machine
from jenga_stream.weights_io import init_record, load_weights, save_weights, split_record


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

    def __getitem__(self, i: int) -> tuple[torch.Tensor, ...]:
        """(crop, visible mask, bits, per-cell code-loss weight, amodal mask)."""
        inst = self.instances[i]
        rng = np.random.default_rng([self.cfg.train.seed, self.epoch, i])
        img, visible, codes, hit = training_sample(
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
            torch.from_numpy(code_weights(visible, hit, self.cfg)).float()[None],
            torch.from_numpy(hit).float()[None],
        )


def code_weights(visible: np.ndarray, hit: np.ndarray, cfg: PoseConfig) -> np.ndarray:
    """Per cell, the weight of its code loss: 1 where the brick is seen; for an amodal net
    ``hidden_code_weight`` where its ray meets the brick behind something; else 0."""
    seen = (visible & hit).astype(np.float32)
    if not cfg.model.amodal:
        return seen
    return seen + cfg.train.hidden_code_weight * (hit & ~visible).astype(np.float32)


def losses(
    logits: torch.Tensor,
    visible: torch.Tensor,
    bits: torch.Tensor,
    valid: torch.Tensor,
    bit_weights: torch.Tensor,
    amodal: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mask loss, weighted bit loss, per-bit error rate on valid cells).

    ``valid``: per-cell weights of the code loss (0/1, or ``code_weights``). ``amodal``:
    the amodal mask target of an amodal net (its last channel); its BCE joins the mask
    loss.
    """
    logits = logits.float()
    nbits = bits.shape[1]
    mask_loss = F.binary_cross_entropy_with_logits(logits[:, :1], visible)
    if amodal is not None:
        mask_loss = mask_loss + F.binary_cross_entropy_with_logits(logits[:, -1:], amodal)
    code_logits = logits[:, 1 : 1 + nbits]
    n = valid.sum().clamp(min=1.0)
    per_bit = (F.binary_cross_entropy_with_logits(code_logits, bits, reduction="none") * valid).sum(
        dim=(0, 2, 3)
    ) / n
    err = (((code_logits > 0).float() != bits).float() * valid).sum(dim=(0, 2, 3)) / n
    return mask_loss, (per_bit * bit_weights).sum() / bit_weights.sum(), err.detach()


def _without_epochs(config: dict[str, Any]) -> dict[str, Any]:
    return {**config, "train": {k: v for k, v in config["train"].items() if k != "epochs"}}


def load_expanding_head(model: RoiUNet, state: dict[str, torch.Tensor]) -> None:
    """Load a visible-only net's ``state`` into the amodal net ``model``: the last
    convolution gets one output more, the amodal mask, which starts as a copy of the
    visible mask's (channel 0): the visible part of a brick is inside it. Every other
    tensor must match."""
    last = {f"head.{len(model.head) - 1}.weight", f"head.{len(model.head) - 1}.bias"}
    merged = {k: torch.cat([v, v[:1]], dim=0) if k in last else v for k, v in state.items()}
    model.load_state_dict(merged)


def hierarchical_weights(err: torch.Tensor, sigma: float) -> torch.Tensor:
    return torch.exp(sigma * torch.minimum(err, 0.5 - err))


def build_code(
    object_source: dict[str, Any], bits: int, per_code: int, seed: int = 0
) -> SurfaceCode:
    """The canonical surface code of the object (a network's own labelling of it:
    ``carried_code``)."""
    model = model_from_source(object_source)
    return SurfaceCode.build(model.sample_surface(per_code * 2**bits, seed=seed), bits)


def carried_orientation(blob: dict[str, Any], bits: int) -> np.ndarray | None:
    """The code orientation a weights file or checkpoint carries (None: canonical)."""
    packed = blob.get("code_orientation")
    return None if packed is None else unpack_orientation(packed.numpy(), bits)


def carried_code(
    blob: dict[str, Any], object_source: dict[str, Any], bits: int, per_code: int
) -> SurfaceCode:
    """The surface code a weights file or checkpoint was trained with, built here.

    Its ``code_centres`` are authoritative: the labelling is matched against this build's
    canonical code, so a file whose orientation flags were written against another
    canonical labelling still reads right; a file with flags only takes them as they are.
    ValueError if the groups themselves differ (another object or sampling)."""
    canonical = build_code(object_source, bits, per_code)
    centres = blob.get("code_centres")
    if centres is None:
        flips = carried_orientation(blob, bits)
        return canonical if flips is None else canonical.oriented(flips)
    return canonical.oriented(canonical.orientation_matching(centres.double().numpy()))


def train_pose(
    data: Path,
    out: Path,
    cfg: PoseConfig | None = None,
    *,
    max_instances: int | None = None,
    progress: bool = True,
    init: Path | None = None,
    loader_workers: int = 1,
) -> dict[str, Any]:
    """Train (or resume) to ``out``. ``init``: start from these pose weights (same
    network and surface code; a visible-only net may start an amodal one, its amodal
    channel then starting as a copy of the visible mask's); ignored on resume."""
    import cv2

    cv2.setNumThreads(0)  # fork-safe loader workers
    cfg = cfg or PoseConfig()
    torch.manual_seed(cfg.train.seed)
    source = load_json(data / "models" / "model_source.json")
    source = {k: v for k, v in source.items() if k != "name"}
    obj = model_from_source(source)
    symmetries = np.stack(obj.symmetries)
    shape = ConvexShape.from_mesh(obj.mesh)
    ckpt, log = out.with_suffix(out.suffix + ".ckpt"), out.with_suffix(out.suffix + ".log.jsonl")
    init_blob, init_rec, expand_head = None, None, False
    # the code: the init net's (it carries it) or, on resume, the run's own
    bits, per_code = cfg.model.bits, cfg.model.samples_per_code
    resumed = torch.load(ckpt, map_location="cpu", weights_only=True) if ckpt.is_file() else None
    code = None if resumed is None else carried_code(resumed, source, bits, per_code)
    if init is not None and resumed is None:  # checked before minutes of image loading
        init_blob = load_weights(init, "pose", required=("code_centres",))
        init_model = PoseConfig.from_dict(init_blob["config"]).model
        if init_model.amodal and not cfg.model.amodal:
            raise ValueError(f"{init} is an amodal net; train with --amodal to start from it")
        if replace(init_model, amodal=cfg.model.amodal) != cfg.model:
            raise ValueError(f"{init} has another network config; it cannot start this training")
        expand_head = cfg.model.amodal and not init_model.amodal
        try:
            code = carried_code(init_blob, source, bits, per_code)
        except ValueError as exc:
            raise ValueError(
                f"{init} was trained with another surface code (another object or sampling: {exc})"
            ) from None
        init_rec = init_record(init, init_blob)
    if code is None:
        code = build_code(source, bits, per_code)
    centres = torch.from_numpy(code.centres.astype(np.float32))
    code_tensors = {
        "code_orientation": torch.from_numpy(pack_orientation(code.orientation)),
        "code_centres": centres,
    }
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
    epoch, step, best = 0, 0, -1.0
    err_ema = torch.full((cfg.model.bits,), 0.25)
    history: list[dict[str, int]] = []
    if resumed is not None:
        state = resumed
        # through from_dict: older checkpoints lack the keys added since (their defaults)
        saved = PoseConfig.from_dict(state["config"]).to_dict()
        if _without_epochs(saved) != _without_epochs(cfg.to_dict()):
            raise ValueError(f"{ckpt} was made with another config; delete it or use another --out")
        # only the schedule's length may change on resume (e.g. shortened to fit the time at hand):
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
        init_rec = state.get("init")
        print(f"resuming from {ckpt} at epoch {epoch}" + (" (--init ignored)" if init else ""))
    elif init_blob is not None and init_rec is not None:
        if expand_head:
            load_expanding_head(model, init_blob["state_dict"])
        else:
            model.load_state_dict(init_blob["state_dict"])
        print(f"starting from {init} ({init_rec['id']})")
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
            num_workers=loader_workers,
            prefetch_factor=4 if loader_workers else None,
        )
        model.train()
        start, sums, count = time.perf_counter(), {"mask": 0.0, "bits": 0.0}, 0
        for x, visible, bits, valid, hit in loader:
            lr_scale = min(1.0, (step + 1) / cfg.train.warmup_steps)
            lr_scale *= 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(step / max(total, 1), 1.0)))
            for g in opt.param_groups:
                g["lr"] = cfg.train.lr * lr_scale
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=train_bf16(cfg.train.bf16)):
                logits = model(x.contiguous(memory_format=torch.channels_last))
            w = hierarchical_weights(err_ema, cfg.train.hier_sigma)
            l_mask, l_bits, err = losses(
                logits, visible, bits, valid, w, hit if cfg.model.amodal else None
            )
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
                **({"init": init_rec} if init_rec else {}),
                **train_machine(cfg.train.bf16),
                "code": {"checksum": code.checksum(), "flipped_nodes": int(code.orientation.sum())},
            }
            save_weights(out, model, cfg.to_dict(), meta, **code_tensors)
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
                **code_tensors,
                **({"init": init_rec} if init_rec else {}),
            },
            ckpt,
        )
    return {"best": best, "weights": str(out)}


@torch.inference_mode()
def validate(model: RoiUNet, samples: PoseSamples, cfg: PoseConfig) -> dict[str, float]:
    """Mask IoU and accuracy of the 8 most significant bits on the seen cells of val crops
    (fixed jitter); for an amodal net also the amodal mask's IoU and the top-8 accuracy
    on the hidden cells."""
    model.eval()
    sums = dict.fromkeys(("inter", "union", "ok", "cells", "a_inter", "a_union", "h_ok", "h"), 0.0)
    for start in range(0, len(samples), 64):
        batch = [samples[i] for i in range(start, min(start + 64, len(samples)))]
        x = torch.stack([b[0] for b in batch])
        visible = torch.stack([b[1] for b in batch]) > 0
        bits = torch.stack([b[2] for b in batch])
        hit = torch.stack([b[4] for b in batch]) > 0
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=train_bf16(cfg.train.bf16)):
            logits = model(x.contiguous(memory_format=torch.channels_last)).float()
        pred = logits[:, :1] > 0
        sums["inter"] += float((pred & visible).sum())
        sums["union"] += float((pred | visible).sum())
        top = min(8, cfg.model.bits)
        right = ((logits[:, 1 : 1 + top] > 0).float() == bits[:, :top]).float()
        seen, hidden = (visible & hit).float(), (hit & ~visible).float()
        sums["ok"] += float((right * seen).sum())
        sums["cells"] += float(seen.sum()) * top
        if cfg.model.amodal:
            a = logits[:, -1:] > 0
            sums["a_inter"] += float((a & hit).sum())
            sums["a_union"] += float((a | hit).sum())
            sums["h_ok"] += float((right * hidden).sum())
            sums["h"] += float(hidden.sum()) * top
    model.train()
    out = {
        "mask_iou": sums["inter"] / max(sums["union"], 1.0),
        "bit_accuracy_top8": sums["ok"] / max(sums["cells"], 1.0),
    }
    if cfg.model.amodal:
        out["amodal_iou"] = sums["a_inter"] / max(sums["a_union"], 1.0)
        out["hidden_bit_accuracy_top8"] = sums["h_ok"] / max(sums["h"], 1.0)
    return out
