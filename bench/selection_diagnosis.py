"""Where the baselines' first picks go, and what a better depth would buy them.

    python bench/selection_diagnosis.py --data data/bricks --split val \
        --predictions out/eval/pred_val.csv [--fractions 0,0.5,1] [--occluded-below 0.85]
        [--pose-gate NAME|FILE]

Prints, for the predictions file of a split (`jenga-stream predict`):
1. the relative distance error of the poses the pose gate passes (``--pose-gate``, as
   ``evaluate``'s; default: the gate of the split's preset), by the GT brick's visible
   fraction;
2. per strategy, where its first pick lands (graspable / not graspable / stray / none),
   with the mean top-1 credit of each kind (the credit averages to mAP);
3. the "what if": every strategy's mAP after the candidates' distances are moved part of
   the way to the truth (`evaluation/diagnosis.py::depth_toward_truth`), for all bricks
   and for the partly hidden ones only (GT visible fraction below --occluded-below).

A diagnosis, not a result: the "what if" rows use the ground truth. "ours" is the default
selection.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.config_file import ConfigError
from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.diagnosis import (
    KINDS,
    OutcomeTally,
    depth_toward_truth,
    pick_outcome,
    ray_match,
)
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.gates import resolve_gate
from jenga_stream.evaluation.predictions import read_predictions
from jenga_stream.evaluation.run import Evaluation
from jenga_stream.evaluation.strategies import Context, accepted_poses, strategies_for
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import SelectionConfig

METHODS = ("random", "confidence", "inertial_only", "vision_only", "ours_top1")
VISIB_BINS = ((0.0, 0.5), (0.5, 0.85), (0.85, 1.01))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="dataset root (holds models/)")
    p.add_argument("--split", default="val")
    p.add_argument("--predictions", type=Path, required=True)
    p.add_argument(
        "--fractions", default="0,0.5,1", help="what-if shares of the depth error removed"
    )
    p.add_argument("--occluded-below", type=float, default=0.85)
    p.add_argument(
        "--pose-gate",
        default=None,
        metavar="NAME|FILE",
        help="the ablation rows' pose gate (as `evaluate --pose-gate`; default: the split's "
        "preset's); ours runs the default selection",
    )
    args = p.parse_args()
    try:
        gate, _ = resolve_gate(args.pose_gate, args.data / args.split)
    except ConfigError as exc:
        raise SystemExit(f"bench/selection_diagnosis.py: {exc}") from None
    strategies = strategies_for(SelectionConfig(), gate)
    fractions = [float(f) for f in args.fractions.split(",")]
    model = load_error_model(args.data / "models")
    box = ObjectBox.from_vertices(model.vertices)
    pred = read_predictions(args.predictions)
    truths = list(iter_split(args.data / args.split))
    tallies = {m: OutcomeTally() for m in METHODS}
    variants = {
        (f, where): Evaluation(
            model, strategies={m: strategies[m] for m in METHODS}, oracle_pose={}
        )
        for f in fractions
        for where in (("all",) if f == 0 else ("all", "occluded"))  # nothing moves at 0
    }
    depth_rows: list[tuple[float, float]] = []
    for truth in truths:
        c = pred.get(truth.key)
        rng = np.random.default_rng([0, truth.scene_id, truth.im_id])
        ctx = Context(truth=truth, rng=rng, diameter=model.diameter, box=box)
        for m in METHODS:
            tallies[m].add(pick_outcome(c, strategies[m](c, ctx), truth, model))
        match = ray_match(c.take(accepted_poses(c, gate)), truth)
        on = match.gt >= 0
        depth_rows += zip(
            truth.visib_fract[match.gt[on]], match.relative_depth_error[on], strict=True
        )
        for (f, where), ev in variants.items():
            below = args.occluded_below if where == "occluded" else np.inf
            ev.update(truth, depth_toward_truth(c, truth, f, below_visib=below))
    print(f"{args.predictions} on {args.data / args.split}: {len(truths)} images")
    a = np.array(depth_rows)
    print("\nrelative distance error of the gated poses, by GT visible fraction")
    for lo, hi in VISIB_BINS:
        e = a[(a[:, 0] >= lo) & (a[:, 0] < hi), 1]
        if len(e):
            q = np.percentile(e, [10, 50, 90])
            print(
                f"  {lo:.2f}-{min(hi, 1.0):.2f}: {len(e):6d} poses  p10 {q[0]:+.3f}  "
                f"p50 {q[1]:+.3f}  p90 {q[2]:+.3f}  |error| > 3%: {np.mean(np.abs(e) > 0.03):.2f}"
            )
    print("\nfirst picks: share of images (mean credit)")
    print("  " + f"{'method':15s}" + "".join(f"{k:>22s}" for k in KINDS) + "   mean credit")
    for m, t in tallies.items():
        cells = "".join(f"{t.share(k):>13.3f} ({t.mean_credit(k):.3f})" for k in KINDS)
        print(f"  {m:15s}{cells}   {t.mean_credit():.3f}")
    print(
        f"\nwhat if (mAP): depth error removed in part, all bricks / visib < {args.occluded_below}"
    )
    print("  " + f"{'removed':>16s}" + "".join(f"{m:>15s}" for m in METHODS))
    for (f, where), ev in variants.items():
        s = ev.compute(bootstrap=0)
        print(f"  {f:>5.2f} {where:>10s}" + "".join(f"{s[m].map:>15.3f}" for m in METHODS))


if __name__ == "__main__":
    main()
