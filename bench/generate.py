"""Dataset generation speed: images/s, single process and with workers, side by side.

    python bench/generate.py [--images 60] [--workers 2]

Renders a fresh val-split sample (640x480, 20-60 bricks a scene, every mask and
file written) into a temporary directory and prints one line per variant.
Wall time includes process start-up and the renderer's first frame.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from jenga_stream.dataset.generate import GenerateJob, generate


def bricks_per_image(split_dir: Path) -> tuple[int, int, float]:
    counts = []
    for info in split_dir.glob("*/scene_gt_info.json"):
        counts += [len(v) for v in json.loads(info.read_text()).values()]
    return min(counts), max(counts), sum(counts) / len(counts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{args.images} images 640x480, split=val seed={args.seed}"
    )
    for workers in sorted({1, args.workers}):
        with tempfile.TemporaryDirectory() as tmp:
            job = GenerateJob(
                out=Path(tmp), split="val", images=args.images, seed=args.seed, workers=workers
            )
            summary = generate(job, progress=False)
            lo, hi, mean = bricks_per_image(Path(tmp) / "val")
            print(
                f"workers={workers}: {summary.images / summary.seconds:.2f} images/s "
                f"({summary.images} images in {summary.seconds:.1f} s; "
                f"bricks/image {lo}-{hi}, mean {mean:.1f})"
            )


if __name__ == "__main__":
    main()
