"""Scoring speed: N images x H hypotheses through every strategy, errors, matching, bootstrap.

    python bench/evaluate.py [--images 1000] [--hypotheses 30]

Synthetic images (no rendering): 3 layers of 3 x 6 bricks seen from about
1.2 m with random tilt, 20% graspable; hypotheses are noisy GT poses of
random visible bricks. The error model is the shipped brick's (1000 ADD-S
points, as `jenga-stream evaluate` uses).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.dataset.bop import write_models
from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.predictions import Candidates
from jenga_stream.evaluation.run import evaluate_images
from jenga_stream.geometry import axis_angle
from jenga_stream.objects import cuboid_model


def synthetic_image(rng: np.random.Generator, im: int, n_hyp: int) -> tuple[ImageTruth, Candidates]:
    tilt = axis_angle(rng.normal(size=3), rng.uniform(0.3, 1.0))
    grid = np.array(
        [[i * 0.245, j * 0.12, k * 0.071] for i in range(3) for j in range(6) for k in range(3)]
    )
    grid -= grid.mean(axis=0)
    t = grid @ tilt.T + [0, 0, 1.2]
    n = len(t)
    r = np.repeat(tilt[None], n, axis=0)
    up = tilt @ [0, 0, 1.0]
    truth = ImageTruth(
        0,
        im,
        np.array([[615.0, 0, 320], [0, 615, 240], [0, 0, 1]]),
        r,
        t,
        rng.random(n) < 0.2,
        rng.uniform(0, 1, n),
        up,
    )
    pick = rng.choice(n, size=n_hyp, replace=n_hyp > n)
    noise = np.stack([axis_angle(rng.normal(size=3), rng.normal(0, 0.05)) for _ in pick])
    cand = Candidates(
        r[pick] @ noise,
        t[pick] + rng.normal(0, 0.01, (n_hyp, 3)),
        rng.uniform(0, 1, n_hyp),
        {"visib_ratio": rng.uniform(0, 1, n_hyp), "height_mm": t[pick] @ up * 1000},
    )
    return truth, cand


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=1000)
    parser.add_argument("--hypotheses", type=int, default=30)
    parser.add_argument("--bootstrap", type=int, default=1000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        write_models(Path(tmp), cuboid_model())
        model = load_error_model(Path(tmp) / "models")
    rng = np.random.default_rng(0)
    images = [synthetic_image(rng, i, args.hypotheses) for i in range(args.images)]
    start = time.perf_counter()
    scores, _ = evaluate_images(model, images, bootstrap=args.bootstrap)
    seconds = time.perf_counter() - start
    print(
        f"scored {args.images} images x {args.hypotheses} hypotheses, {len(scores)} methods, "
        f"bootstrap {args.bootstrap}: {seconds:.1f} s ({1000 * seconds / args.images:.1f} ms/image)"
    )


if __name__ == "__main__":
    main()
