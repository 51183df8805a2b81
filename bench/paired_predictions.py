"""Two predictions files of one split, e.g. two runtimes or precisions: each one's ours
top-1 mAP and coverage, and the paired difference with a 95% interval that resamples
whole scenes on both sides together.

    python bench/paired_predictions.py DATA SPLIT A.csv B.csv [--also DATA SPLIT A.csv B.csv]...
        [--bootstrap 2000] [--selection NAME|FILE]

A and B are ``jenga-stream predict`` files of DATA/SPLIT (say ``--backend openvino
--precision int8`` and ``--backend torch --precision fp32``); the difference is A - B.
Each ``--also`` adds another split's pair; the difference pooled over all the splits
follows, each split's scenes resampled as their own clusters. ``--selection``: the
selection ours runs on both (default: the shipped one).
"""

from __future__ import annotations

import argparse
import os
from functools import partial
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from jenga_stream.config_file import ConfigError
from jenga_stream.evaluation.run import replay_split
from jenga_stream.evaluation.scores import MethodAccumulator, paired_map_difference, pooled
from jenga_stream.evaluation.strategies import ours
from jenga_stream.selection.files import load_selection
from jenga_stream.selection.select import SelectionConfig


def accumulate(
    data: Path, split: str, predictions: Path, cfg: SelectionConfig
) -> MethodAccumulator:
    ev = replay_split(data, split, predictions, {"ours_top1": partial(ours, k=1, cfg=cfg)})
    return ev.accumulators["ours_top1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("split")
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument(
        "--also",
        nargs=4,
        action="append",
        default=[],
        metavar=("DATA", "SPLIT", "A", "B"),
        help="another split's pair of files; the pooled difference is printed too",
    )
    ap.add_argument("--bootstrap", type=int, default=2000)
    ap.add_argument(
        "--selection", default="default", help="the selection ours runs (as `evaluate --selection`)"
    )
    args = ap.parse_args()
    try:
        cfg = load_selection(args.selection)
    except ConfigError as exc:
        raise SystemExit(f"bench/paired_predictions.py: {exc}") from None
    pairs = [(args.data, args.split, args.a, args.b)]
    pairs += [(Path(d), split, Path(a), Path(b)) for d, split, a, b in args.also]
    sides: tuple[list[MethodAccumulator], list[MethodAccumulator]] = ([], [])
    for data, split, a_csv, b_csv in pairs:
        print(f"{data / split}:")
        acc = (accumulate(data, split, a_csv, cfg), accumulate(data, split, b_csv, cfg))
        for p, a in zip((a_csv, b_csv), acc, strict=True):
            s = a.compute(bootstrap=0)
            print(f"  {p}: ours top-1 mAP {s.map:.4f}, coverage {s.coverage:.3f} ({len(a)} images)")
        report("  A - B", *acc, args.bootstrap)
        sides[0].append(acc[0])
        sides[1].append(acc[1])
    if len(pairs) > 1:
        report(
            f"pooled over {len(pairs)} splits, A - B",
            pooled(sides[0]),
            pooled(sides[1]),
            args.bootstrap,
        )


def report(label: str, a: MethodAccumulator, b: MethodAccumulator, bootstrap: int) -> None:
    d, lo, hi = paired_map_difference(a, b, bootstrap=bootstrap)
    print(f"{label}: {d:+.4f}, paired 95% interval {lo:+.4f}..{hi:+.4f} (scenes resampled)")


if __name__ == "__main__":
    main()
