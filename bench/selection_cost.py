"""The selection stage's own time per frame, for several selections side by side.

    python bench/selection_cost.py DATA:SPLIT:PREDICTIONS --selection A [--selection B ...]
        [--images 300] [--rounds 3]

Replays ``select()`` (the filters, the isolation rule, the ranking) over the candidates
of a ``jenga-stream predict`` file, as ``evaluate`` does: no networks, no visibility
ratio (the file holds it). The selections run interleaved, image by image, so a drift of
the machine's speed moves them alike. Prints p50 / p90 / mean ms per frame for each,
with the candidates per frame.
"""

from __future__ import annotations

import argparse
import os
import time
from functools import partial
from itertools import islice
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.config_file import ConfigError
from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.predictions import read_predictions
from jenga_stream.evaluation.run import Evaluation
from jenga_stream.evaluation.strategies import Context, ours
from jenga_stream.evaluation.sweep import label
from jenga_stream.selection.files import load_selection


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("split", help="DATA:SPLIT:PREDICTIONS")
    ap.add_argument("--selection", action="append", required=True, metavar="NAME|FILE")
    ap.add_argument("--images", type=int, default=300, help="the first N images")
    ap.add_argument("--rounds", type=int, default=3, help="timed passes over the images")
    args = ap.parse_args()
    parts = args.split.split(":", 2)
    if len(parts) != 3:
        raise SystemExit(f"selection_cost: {args.split!r} is not DATA:SPLIT:PREDICTIONS")
    data, split, predictions = Path(parts[0]), parts[1], Path(parts[2])
    try:
        configs = [load_selection(s) for s in args.selection]
        model = load_error_model(data / "models")
        pred = read_predictions(predictions)
        truths = list(islice(iter_split(data / split), args.images))
    except (ConfigError, OSError, ValueError) as exc:
        raise SystemExit(f"selection_cost: {exc}") from None
    box = Evaluation(model, strategies={}, oracle_pose={}).box
    runs = [partial(ours, k=1, cfg=c) for c in configs]
    times: list[list[float]] = [[] for _ in configs]
    sizes = []
    for round_ in range(args.rounds + 1):  # the first pass warms up
        for truth in truths:
            c = pred.get(truth.key)
            ctx = Context(truth, np.random.default_rng(0), model.diameter, box)
            if round_ == 1:
                sizes.append(len(c))
            for i, run in enumerate(runs):
                start = time.perf_counter()
                run(c, ctx)
                if round_:
                    times[i].append((time.perf_counter() - start) * 1000.0)
    print(f"# {len(truths)} images of {data / split}, {np.mean(sizes):.1f} candidates a frame")
    print(f"# (median {np.median(sizes):.0f}, max {max(sizes)}); {args.rounds} rounds")
    for spec, cfg, t in zip(args.selection, configs, times, strict=True):
        v = np.array(t)
        print(
            f"{spec}: p50 {np.percentile(v, 50):.2f} ms, p90 {np.percentile(v, 90):.2f} ms, "
            f"mean {v.mean():.2f} ms  ({label(cfg)})"
        )


if __name__ == "__main__":
    main()
