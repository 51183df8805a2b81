"""What a split's scenes are like: why a selection baseline scores what it does there.

    python bench/scene_stats.py data/bricks_s4/test [data/paper_s1/test ...] [--perfect-poses]

Per split (ground truth only, no network): bricks per scene and per image, bricks at
least 10% visible per image, the share of those that are graspable (the paper's rule),
the layers per stack, and the expected precision of a pick drawn uniformly from the
bricks at least 10% visible (a pose-free stand-in for the random baseline).

``--perfect-poses`` adds what the all-poses and random rows read when every brick at least
10% visible is a candidate at its GT pose (``evaluation/neighbour_credit.py``): their mAP,
random / all, and per error type the credit ratio (picks within a threshold of some
graspable brick against one-to-one matches), the part of random / all that comes from
neighbours of graspable bricks.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.neighbour_credit import split_credit


def layers(split: Path) -> Counter[int]:
    """Stacks by their number of grid layers (scene_spec.json)."""
    out: Counter[int] = Counter()
    for path in sorted(split.glob("*/scene_spec.json")):
        spec = json.loads(path.read_text())
        per_stack: dict[int, int] = {}
        for b in spec["bricks"]:
            if b["layer"] >= 0:
                per_stack[b["stack"]] = max(per_stack.get(b["stack"], 0), b["layer"] + 1)
        out.update(per_stack.values())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("splits", type=Path, nargs="+", help="split directories (<root>/<split>)")
    p.add_argument(
        "--perfect-poses",
        action="store_true",
        help="also score all poses and random on GT poses (needs <root>/models)",
    )
    args = p.parse_args()
    extra = (
        " | perfect poses: all poses | random | random/all | credit ADD-S | credit MSSD"
        if args.perfect_poses
        else ""
    )
    print(
        "split | images | bricks/image | >=10% visible/image | graspable share | "
        "uniform pick graspable | layers (min-median-max) | stacks/scene" + extra
    )
    for split in args.splits:
        try:
            truths = list(iter_split(split))
        except FileNotFoundError as exc:
            raise SystemExit(f"{exc} (jenga-stream generate)") from None
        bricks = np.array([len(t.graspable) for t in truths])
        seen = [t.visib_fract >= 0.1 for t in truths]
        n_seen = np.array([s.sum() for s in seen])
        n_grasp = np.array([(t.graspable & s).sum() for t, s in zip(truths, seen, strict=True)])
        share = n_grasp.sum() / max(n_seen.sum(), 1)
        uniform = float(np.mean([g / n for g, n in zip(n_grasp, n_seen, strict=True) if n]))
        lay = layers(split)
        stacks = sum(lay.values()) / max(len(list(split.glob("*/scene_spec.json"))), 1)
        flat = sorted(k for k, v in lay.items() for _ in range(v))
        row = (
            f"{split} | {len(truths)} | {bricks.mean():.1f} | {n_seen.mean():.1f} | "
            f"{share:.3f} ({n_grasp.sum()} of {n_seen.sum()}) | {uniform:.3f} | "
            f"{flat[0]}-{flat[len(flat) // 2]}-{flat[-1]} | {stacks:.2f}"
        )
        if args.perfect_poses:
            models = split.parent / "models"
            if not models.is_dir():
                raise SystemExit(f"--perfect-poses needs the object models: no {models}")
            c = split_credit(load_error_model(models), truths)
            row += (
                f" | {c.all_poses_map:.3f} | {c.random_map:.3f} | "
                f"{c.random_map / max(c.all_poses_map, 1e-9):.2f} | "
                f"{c.credit_ratio[0]:.2f} | {c.credit_ratio[1]:.2f}"
            )
        print(row)


if __name__ == "__main__":
    main()
