"""Detector latency per 640x480 frame (resize + network + decoding), eager fp32 vs the
shipped fast variant (BN and input scale folded, bf16 weights, NHWC for AMX, frozen graph;
detector/infer.py::fast_variant), side by side in one run, with session 11's variant
(area resize, eager bf16 graph) beside them.

    python bench/detector.py [--frames 100] [--weights PATH] [--also-size WxH ...]

``--also-size``: the shipped bf16 variant again with frames resized to that size instead of
the weights' own (session 11: 512x384, the training size, beside the shipped 576x448).

Frames are rendered test-split images when --data is given, else random noise.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import torch

from jenga_stream.detector.config import InferenceConfig
from jenga_stream.detector.infer import Detector


def frames(data: Path | None, n: int) -> list[np.ndarray]:
    if data is not None:
        from jenga_stream.detector.data import load_rgb, read_split

        return [load_rgb(it.path) for it in read_split(data, limit=n)]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(n)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--data", type=Path, default=None, help="a BOP split directory")
    parser.add_argument("--also-size", action="append", default=[], metavar="WxH")
    args = parser.parse_args()
    imgs = frames(args.data, args.frames)
    threads = torch.get_num_threads()
    print(f"# torch {torch.__version__}, {threads} threads, {len(imgs)} frames 640x480")
    # name, bf16, frozen graph, resize, other size
    variants: list[tuple[str, bool, bool, str | None, InferenceConfig | None]] = [
        ("eager fp32", False, False, None, None),
        ("fast variant (shipped)", True, True, None, None),
        ("session 11: area, eager bf16", True, False, "area", None),
    ]
    for text in args.also_size:
        size = InferenceConfig.parse(text)
        variants.append((f"shipped at {size.width}x{size.height}", True, True, None, size))
    for name, bf16, freeze, resize, size in variants:
        det = Detector(args.weights, bf16=bf16, freeze=freeze)
        if size is not None:
            det.config = replace(det.config, infer=replace(size, resize=det.config.infer.resize))
        if resize is not None:
            det.config = replace(det.config, infer=replace(det.config.infer, resize=resize))
        for img in imgs[:5]:
            det(img)  # warm-up
        ms = []
        for img in imgs:
            t = time.perf_counter()
            det(img)
            ms.append(1000 * (time.perf_counter() - t))
        p50, p90 = np.percentile(ms, [50, 90])
        w, h = det.config.input_size
        print(
            f"{name:<30} p50 {p50:6.1f} ms   p90 {p90:6.1f} ms   "
            f"({det.weights_id}, input {w}x{h}, {det.config.infer.resize})"
        )


if __name__ == "__main__":
    main()
