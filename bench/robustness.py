"""The pipeline's selection on splits that each shift one condition past the training range.

    python bench/robustness.py [--images 300] [--seed 9] [--root data/robust] [--only NAME ...]

Each shift is an override of the generator (synth/overrides.py) on top of the default
scenes, written to ``<root>/<name>.yaml``; every split has the same seed, so the stacks
are the same and only the named condition moves. Per shift: ``generate``, ``predict``
(the shipped networks, ``--backend auto``), ``evaluate``; then one table of ours top-1
mAP, its coverage and top-1 success, and the paper's baselines, beside the unshifted
split. The networks were trained on the default scenes: camera 0.8-2.2 m away at
30-88 degrees elevation, ambient 0.15-0.5, 1-3 lights, no sensor effects. Splits and
reports stay under ``--root`` (a split already there is reused).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

#: name -> (what moves, overrides); "none" is the unshifted reference
SHIFTS: dict[str, tuple[str, dict]] = {
    "none": ("the default scenes", {}),
    "far": (
        "camera 2.4-3.2 m away (trained: 0.8-2.2)",
        {"camera": {"distance_range_m": [2.4, 3.2]}},
    ),
    "low": (
        "elevation 12-25 deg (trained: 30-88)",
        {"camera": {"elevation_range_deg": [12.0, 25.0]}},
    ),
    "dark": (
        "ambient 0.02-0.08, weak lights (trained: 0.15-0.5)",
        {"scene": {"ambient_range": [0.02, 0.08], "point_intensity_range": [2.0, 6.0]}},
    ),
    "overcast": (
        "6-8 dim lights, ambient 0.6-0.8, no sun",
        {
            "scene": {
                "n_lights_range": [6, 8],
                "point_intensity_range": [2.0, 5.0],
                "ambient_range": [0.6, 0.8],
                "p_directional": 0.0,
            }
        },
    ),
    "noise": (
        "sensor noise 6-12 levels (trained: none)",
        {"sensor": {"noise_std_range": [6.0, 12.0]}},
    ),
    "motion": (
        "motion blur 5-11 px (trained: none)",
        {"sensor": {"motion_blur_px_range": [5.0, 11.0]}},
    ),
    "defocus": (
        "defocus sigma 1.5-3 px (trained: none)",
        {"sensor": {"defocus_px_range": [1.5, 3.0]}},
    ),
    "jpeg": ("JPEG quality 10-30 (trained: 95)", {"sensor": {"jpeg_quality_range": [10, 30]}}),
    "exposure": (
        "exposure x0.45-0.6, white balance off by 0.2-0.3",
        {"sensor": {"exposure_range": [0.45, 0.6], "white_balance_range": [0.2, 0.3]}},
    ),
    "colour": (
        "brick tint 0.6-1.4 per channel, 8 clays (trained: 0.85-1.15, 4)",
        {"scene": {"brick_tint_range": [0.6, 1.4], "brick_materials": 8}},
    ),
}
METHODS = ("ours_top1", "vision_only", "inertial_only", "confidence", "random")


def run(cmd: list[str]) -> None:
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=300)
    p.add_argument("--seed", type=int, default=9)
    p.add_argument("--root", type=Path, default=Path("data/robust"))
    p.add_argument("--only", nargs="*", default=None, help="these shifts (and none)")
    args = p.parse_args()
    exe = str(Path(sys.executable).with_name("jenga-stream"))
    names = list(SHIFTS) if not args.only else ["none", *[n for n in args.only if n != "none"]]
    args.root.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in names:
        what, overrides = SHIFTS[name]
        cfg = args.root / f"{name}.json"
        cfg.write_text(json.dumps(overrides, indent=1) + "\n")
        data, pred, rep = args.root / name, args.root / f"{name}.csv", args.root / f"{name}_eval"
        run(
            [
                exe,
                "generate",
                "--out",
                str(data),
                "--split",
                "test",
                "--images",
                str(args.images),
                "--seed",
                str(args.seed),
                "--config",
                str(cfg),
                "--workers",
                "2",
                "--no-progress",
            ]
        )
        if not pred.exists():
            run(
                [
                    exe,
                    "predict",
                    "--data",
                    str(data),
                    "--split",
                    "test",
                    "--out",
                    str(pred),
                    "--no-progress",
                ]
            )
        run(
            [
                exe,
                "evaluate",
                "--data",
                str(data),
                "--split",
                "test",
                "--predictions",
                str(pred),
                "--out",
                str(rep),
                "--bootstrap",
                "200",
            ]
        )
        methods = json.loads((rep / "report.json").read_text())["methods"]
        rows.append((name, what, methods))
    print(f"\n# {args.images} images a split, seed {args.seed}; mAP of each method")
    print(
        "| shift | what moves | ours top-1 | coverage | top-1 success | "
        + " | ".join(METHODS[1:])
        + " |"
    )
    print("|---|---|---|---|---|" + "---|" * (len(METHODS) - 1))
    for name, what, m in rows:
        o = m["ours_top1"]
        rest = " | ".join(f"{m[k]['map']:.3f}" for k in METHODS[1:])
        ours = f"{o['map']:.3f} | {o['coverage']:.3f} | {o['top1_success']:.3f}"
        print(f"| {name} | {what} | {ours} | {rest} |")


if __name__ == "__main__":
    main()
