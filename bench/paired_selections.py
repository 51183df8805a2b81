"""Two selections on the same predictions: each one's ours top-1 mAP and coverage per split,
and the paired difference A - B with a 95% interval that resamples whole scenes, per split
and pooled over the splits (each split's scenes its own clusters).

    python bench/paired_selections.py DATA:SPLIT:PREDICTIONS [...] --a NAME|FILE
        [--b NAME|FILE] [--k 1 2 3] [--bootstrap 2000]

A and B are what ``evaluate --selection`` takes (a name, or a YAML / JSON file of
SelectionConfig fields; a sweep's best.json too); B defaults to the shipped default.
This is the check that a sweep's choice on one val split holds on another. ``--k``: the
top-k mAPs compared (default top-1), all from one pass over the files.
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
from jenga_stream.evaluation.sweep import label
from jenga_stream.selection.files import load_selection
from jenga_stream.selection.select import SelectionConfig


def accumulate(
    data: Path,
    split: str,
    predictions: Path,
    a: SelectionConfig,
    b: SelectionConfig,
    ks: tuple[int, ...] = (1,),
) -> dict[int, tuple[MethodAccumulator, MethodAccumulator]]:
    """For each k, the top-k accumulators of A and of B."""
    strategies = {}
    for k in ks:
        strategies[f"a{k}"] = partial(ours, k=k, cfg=a)
        strategies[f"b{k}"] = partial(ours, k=k, cfg=b)
    ev = replay_split(data, split, predictions, strategies)
    if ev.unavailable:
        raise ValueError(f"{predictions} cannot replay the selections: {ev.unavailable}")
    return {k: (ev.accumulators[f"a{k}"], ev.accumulators[f"b{k}"]) for k in ks}


def report(name: str, a: MethodAccumulator, b: MethodAccumulator, bootstrap: int) -> None:
    sa, sb = a.compute(bootstrap=0), b.compute(bootstrap=0)
    d, lo, hi = paired_map_difference(a, b, bootstrap=bootstrap)
    verdict = "A higher" if lo > 0 else ("B higher" if hi < 0 else "within noise")
    print(
        f"{name} ({len(a)} images): A {sa.map:.4f} (coverage {sa.coverage:.3f}), "
        f"B {sb.map:.4f} (coverage {sb.coverage:.3f}); A - B {d:+.4f} ({lo:+.4f}..{hi:+.4f}) "
        f"{verdict}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("splits", nargs="+", help="DATA:SPLIT:PREDICTIONS")
    ap.add_argument("--a", required=True, metavar="NAME|FILE", help="the challenger")
    ap.add_argument(
        "--b", default="default", metavar="NAME|FILE", help="the incumbent (default: the default)"
    )
    ap.add_argument("--k", type=int, nargs="+", default=[1], help="top-k mAPs (default 1)")
    ap.add_argument("--bootstrap", type=int, default=2000)
    args = ap.parse_args()
    ks = tuple(dict.fromkeys(args.k))
    if min(ks) < 1:
        raise SystemExit("paired_selections: --k takes picks counts of at least 1")
    try:
        a, b = load_selection(args.a), load_selection(args.b)
    except ConfigError as exc:
        raise SystemExit(f"paired_selections: {exc}") from None
    print(f"A: {label(a)}\nB: {label(b)}")
    sides: dict[int, tuple[list[MethodAccumulator], list[MethodAccumulator]]]
    sides = {k: ([], []) for k in ks}
    for spec in args.splits:
        parts = spec.split(":", 2)
        if len(parts) != 3:
            raise SystemExit(f"paired_selections: {spec!r} is not DATA:SPLIT:PREDICTIONS")
        data, split, predictions = parts
        try:
            accs = accumulate(Path(data), split, Path(predictions), a, b, ks)
        except (OSError, ValueError) as exc:
            raise SystemExit(f"paired_selections: {exc}") from None
        for k, acc in accs.items():
            report(f"{data}/{split}, top-{k}", *acc, args.bootstrap)
            sides[k][0].append(acc[0])
            sides[k][1].append(acc[1])
    if len(args.splits) > 1:
        for k, side in sides.items():
            n = len(args.splits)
            report(f"pooled over {n} splits, top-{k}", *map(pooled, side), args.bootstrap)


if __name__ == "__main__":
    main()
