"""Choose a preset's pose gate (jenga_stream/evaluation/gates.py) on its val split.

    python bench/baseline_gate.py DATA:SPLIT:PREDICTIONS [--incumbent NAME|FILE]
        [--bootstrap 2000] [--show 15]
    python bench/baseline_gate.py DATA:SPLIT:PREDICTIONS [...] --check NAME|FILE
        [--incumbent NAME|FILE]

Every gate of a grid (PnP inliers x contradicted share x unexplained share) runs inertial
only and vision only over one pass of the split. The choice is inertial only's best val
mAP among the gates whose coverage covers enough images (the sweep's rule: a 95% Wilson
lower bound of at least 0.95), and it replaces the incumbent gate (default: the default gate,
the default selection's pose rules) only when the paired 95% interval of the
mAP difference, scenes resampled, is clear of 0 (``sweep_verdict.RULE``). Vision only is
printed beside it: the gate is one for all the ablation rows. Run it on a val split.

``--check GATE`` scores one gate against the incumbent on each split given and pooled
(each split's scenes their own clusters): the paired differences of inertial only, vision
only and the oracle selection. That is how a val choice is checked on test; the whole
ablation order with a gate is ``bench/ablation.py --pose-gate``.
"""

from __future__ import annotations

import argparse
import itertools
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from jenga_stream.config_file import ConfigError
from jenga_stream.evaluation.gates import PoseGate, load_gate
from jenga_stream.evaluation.run import replay_split
from jenga_stream.evaluation.scores import MethodAccumulator, paired_map_difference, pooled
from jenga_stream.evaluation.strategies import (
    Strategy,
    confidence,
    inertial_only,
    on_accepted_poses,
    oracle_selection,
    vision_only,
)
from jenga_stream.evaluation.sweep import MIN_COVERAGE, coverage_lower_bound
from jenga_stream.evaluation.sweep_verdict import RULE, replaces

INLIERS = (100, 200, 250, 300, 350)
CONTRADICTED = (1.0, 0.2, 0.05, 0.03, 0.02)
UNEXPLAINED = (1.0, 0.15, 0.05, 0.03, 0.02)


def grid(incumbent: PoseGate) -> list[PoseGate]:
    gates = [PoseGate(*g) for g in itertools.product(INLIERS, CONTRADICTED, UNEXPLAINED)]
    return gates if incumbent in gates else [incumbent, *gates]


def tag(g: PoseGate) -> str:
    return (
        f"inliers>={g.min_inliers} contradicted<={g.max_contradicted} "
        f"unexplained<={g.max_unexplained}"
    )


def accumulate(spec: str, strategies: dict[str, Strategy]) -> dict[str, MethodAccumulator]:
    data, split, pred = spec.split(":")
    return replay_split(Path(data), split, Path(pred), strategies).accumulators


def choose(spec: str, incumbent: PoseGate, show: int, bootstrap: int) -> None:
    gates = grid(incumbent)
    strategies: dict[str, Strategy] = {"confidence": confidence}
    for i, g in enumerate(gates):
        strategies[f"inertial{i}"] = on_accepted_poses(inertial_only, g)
        strategies[f"vision{i}"] = on_accepted_poses(vision_only, g)
    acc = accumulate(spec, strategies)
    scores = {name: a.compute(bootstrap=0) for name, a in acc.items()}
    covers = [
        coverage_lower_bound(scores[f"inertial{i}"]) >= MIN_COVERAGE for i in range(len(gates))
    ]
    ranked = sorted(range(len(gates)), key=lambda i: -scores[f"inertial{i}"].map)
    print(f"{spec}: {len(gates)} gates, {len(acc['confidence'])} images")
    print(f"confidence {scores['confidence'].map:.4f} (no gate)")
    print("inertial only mAP / coverage, vision only mAP / coverage, gate:")
    inc = gates.index(incumbent)
    for i in dict.fromkeys([*ranked[:show], inc]):  # the incumbent last, once
        s, v = scores[f"inertial{i}"], scores[f"vision{i}"]
        mark = " (incumbent)" if i == inc else ("" if covers[i] else " (covers too few)")
        print(
            f"  {s.map:.4f} / {s.coverage:.3f}   {v.map:.4f} / {v.coverage:.3f}   "
            f"{tag(gates[i])}{mark}"
        )
    covering = [i for i in ranked if covers[i]]
    if not covering:
        print(f"choice: {tag(incumbent)} (the incumbent stays: no gate covers enough images)")
        return
    best = covering[0]
    d, lo, hi = paired_map_difference(
        acc[f"inertial{best}"], acc[f"inertial{inc}"], bootstrap=bootstrap
    )
    chosen = best if replaces((lo, hi), covers[inc], True) else inc
    print(f"best covering gate: {tag(gates[best])}")
    print(f"  inertial only, best - incumbent: {d:+.4f} ({lo:+.4f}..{hi:+.4f})")
    for name, i in (("best", best), ("incumbent", inc)):
        d, lo, hi = paired_map_difference(
            acc[f"inertial{i}"], acc["confidence"], bootstrap=bootstrap
        )
        print(f"  inertial only - confidence, {name} gate: {d:+.4f} ({lo:+.4f}..{hi:+.4f})")
    print(f"rule: {RULE}")
    print(f"choice: {tag(gates[chosen])}" + (" (the incumbent stays)" if chosen == inc else ""))


CHECKED = {
    "inertial_only": inertial_only,
    "vision_only": vision_only,
    "oracle_selection": oracle_selection,
}


def check(specs: list[str], gate: PoseGate, incumbent: PoseGate, bootstrap: int) -> None:
    strategies: dict[str, Strategy] = {}
    for name, method in CHECKED.items():
        strategies[f"{name} new"] = on_accepted_poses(method, gate)
        strategies[f"{name} incumbent"] = on_accepted_poses(method, incumbent)
    print(f"{tag(gate)} against the incumbent {tag(incumbent)}")
    parts = []
    for spec in specs:
        parts.append(accumulate(spec, strategies))
        report(spec, parts[-1], bootstrap)
    if len(parts) > 1:
        report("pooled", {k: pooled([p[k] for p in parts]) for k in strategies}, bootstrap)


def report(name: str, acc: dict[str, MethodAccumulator], bootstrap: int) -> None:
    print(f"{name} ({len(acc['inertial_only new'])} images):")
    for method in CHECKED:
        a, b = acc[f"{method} new"], acc[f"{method} incumbent"]
        d, lo, hi = paired_map_difference(a, b, bootstrap=bootstrap)
        sa, sb = a.compute(bootstrap=0), b.compute(bootstrap=0)
        print(
            f"  {method}: {sa.map:.4f} (coverage {sa.coverage:.3f}) against {sb.map:.4f} "
            f"({sb.coverage:.3f}), paired {d:+.4f} ({lo:+.4f}..{hi:+.4f})"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("splits", nargs="+", help="DATA:SPLIT:PREDICTIONS (one val split to choose)")
    ap.add_argument("--incumbent", default="default", help="the gate to beat, a name or file")
    ap.add_argument("--check", default=None, help="score this gate (a name or file) instead")
    ap.add_argument("--bootstrap", type=int, default=2000)
    ap.add_argument("--show", type=int, default=15, help="print the best N gates")
    args = ap.parse_args()
    if args.bootstrap < 1:
        raise SystemExit("bench/baseline_gate.py: --bootstrap must be at least 1")
    bad = [s for s in args.splits if s.count(":") != 2]
    if bad:
        raise SystemExit(f"bench/baseline_gate.py: {bad[0]!r} is not DATA:SPLIT:PREDICTIONS")
    try:
        incumbent = load_gate(args.incumbent)
        gate = load_gate(args.check) if args.check else None
    except ConfigError as exc:
        raise SystemExit(f"bench/baseline_gate.py: {exc}") from None
    if gate is not None:
        check(args.splits, gate, incumbent, args.bootstrap)
    elif len(args.splits) > 1:
        raise SystemExit("bench/baseline_gate.py: a gate is chosen on one val split (or --check)")
    else:
        choose(args.splits[0], incumbent, args.show, args.bootstrap)


if __name__ == "__main__":
    main()
