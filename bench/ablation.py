"""The ablation's ordering: each method's mAP and the paired differences of the
ordering random < confidence < inertial only, vision only < ours top-1, per split and
pooled over the splits, with 95% intervals that resample whole scenes together.

    python bench/ablation.py data/bricks_s1:test:P1.csv data/bricks_s2:test:P2.csv ...
        [--bootstrap 2000] [--selection NAME|FILE] [--pose-gate NAME|FILE]

Each argument is DATA:SPLIT:PREDICTIONS (a ``jenga-stream predict`` file). A paired
difference resamples the same scenes on both sides, so it is much tighter than the two
methods' own intervals; pooled, each split's scenes stay its own clusters. The ablation
rows choose from the poses ``--pose-gate`` passes (as ``evaluate --pose-gate``: default, the
gate of the preset each split was generated with).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from jenga_stream.config_file import ConfigError
from jenga_stream.evaluation.gates import resolve_gate
from jenga_stream.evaluation.run import replay_split
from jenga_stream.evaluation.scores import MethodAccumulator, paired_map_difference, pooled
from jenga_stream.evaluation.strategies import strategies_for
from jenga_stream.selection.files import load_selection

METHODS = ("random", "confidence", "inertial_only", "vision_only", "ours_top1")
#: (a, b): the ordering says mAP(a) > mAP(b)
PAIRS = (
    ("confidence", "random"),
    ("inertial_only", "confidence"),
    ("vision_only", "confidence"),
    ("ours_top1", "inertial_only"),
    ("ours_top1", "vision_only"),
)


def report(name: str, acc: dict[str, MethodAccumulator], bootstrap: int) -> None:
    maps = {m: acc[m].compute(bootstrap=0).map for m in METHODS}
    print(
        f"{name} ({len(acc['random'])} images): " + "  ".join(f"{m} {maps[m]:.3f}" for m in METHODS)
    )
    for a, b in PAIRS:
        d, lo, hi = paired_map_difference(acc[a], acc[b], bootstrap=bootstrap)
        verdict = "holds" if lo > 0 else ("reversed" if hi < 0 else "within noise")
        print(f"  {a} - {b}: {d:+.3f} ({lo:+.3f}..{hi:+.3f})  {verdict}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("splits", nargs="+", help="DATA:SPLIT:PREDICTIONS")
    ap.add_argument("--bootstrap", type=int, default=2000)
    ap.add_argument(
        "--selection", default="default", help="the selection ours runs (as `evaluate --selection`)"
    )
    ap.add_argument(
        "--pose-gate",
        default=None,
        metavar="NAME|FILE",
        help="the ablation rows' pose gate (as `evaluate --pose-gate`; default: the gate of "
        "each split's preset)",
    )
    args = ap.parse_args()
    if args.bootstrap < 1:
        raise SystemExit("bench/ablation.py: --bootstrap must be at least 1")
    try:
        selection = load_selection(args.selection)
    except ConfigError as exc:
        raise SystemExit(f"bench/ablation.py: {exc}") from None
    parts: list[dict[str, MethodAccumulator]] = []
    for spec in args.splits:
        try:
            data, split, pred = spec.split(":")
        except ValueError:
            raise SystemExit(f"bench/ablation.py: {spec!r} is not DATA:SPLIT:PREDICTIONS") from None
        try:
            gate, source = resolve_gate(args.pose_gate, Path(data) / split)
        except ConfigError as exc:
            raise SystemExit(f"bench/ablation.py: {exc}") from None
        strategies = strategies_for(selection, gate)
        ev = replay_split(Path(data), split, Path(pred), {m: strategies[m] for m in METHODS})
        parts.append(ev.accumulators)
        report(
            f"{data}/{split} {Path(pred).name}, pose gate {source}", ev.accumulators, args.bootstrap
        )
    if len(parts) > 1:
        report("pooled", {m: pooled([p[m] for p in parts]) for m in METHODS}, args.bootstrap)


if __name__ == "__main__":
    main()
