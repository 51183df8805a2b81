"""Detector latency per 640x480 frame (resize + network + decoding) on several runtimes
side by side in one run: what ``auto`` picks on this CPU, eager torch fp32, and any
others named (runtime/choice.py).

    python bench/detector.py [--frames 100] [--weights PATH] [--runtimes auto,torch:fp32,...]
        [--also-size WxH ...]

``--also-size``: the ``auto`` runtime again with frames resized to that size instead of
the weights' own (e.g. 512x384, the training size, beside the shipped 576x448).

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
from jenga_stream.runtime.choice import Runtime, from_spec
from jenga_stream.runtime.cpu import probe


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
    parser.add_argument("--runtimes", default="auto,torch:fp32", help="backend:precision,...")
    args = parser.parse_args()
    imgs = frames(args.data, args.frames)
    print(f"# torch {torch.__version__}, {len(imgs)} frames 640x480; CPU {probe().describe()}")
    variants: list[tuple[Runtime, InferenceConfig | None]] = [
        (from_spec(s), None) for s in args.runtimes.split(",")
    ]
    for text in args.also_size:
        variants.append((from_spec("auto"), InferenceConfig.parse(text)))
    for rt, size in variants:
        det = Detector(args.weights, runtime=rt)
        name = f"{rt.backend} {rt.precision}" + ("" if size is None else " (other size)")
        if size is not None:
            det.config = replace(det.config, infer=replace(size, resize=det.config.infer.resize))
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
