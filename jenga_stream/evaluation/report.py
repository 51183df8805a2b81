"""Table I and Table II in the paper's layout, ``report.json`` and precision plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from jenga_stream.evaluation.matching import THRESHOLDS
from jenga_stream.evaluation.scores import METRICS, MethodScores

#: The paper's values on ITS synthetic test split (AP_ADD-S, AP_MSSD, mAP): a reference.
PAPER: dict[str, tuple[float, float, float]] = {
    "all_poses": (0.19, 0.16, 0.17),
    "ours_top1": (0.84, 0.74, 0.79),
    "ours_top2": (0.74, 0.66, 0.70),
    "ours_top3": (0.68, 0.62, 0.65),
    "random": (0.18, 0.17, 0.17),
    "confidence": (0.64, 0.57, 0.60),
    "inertial_only": (0.68, 0.55, 0.61),
    "vision_only": (0.81, 0.66, 0.73),
}
TABLE_I = (
    ("All poses", "all_poses"),
    ("All accepted poses", "all_poses_accepted"),
    ("Ours top-1", "ours_top1"),
    ("Ours top-2", "ours_top2"),
    ("Ours top-3", "ours_top3"),
    ("Oracle pose top-1", "oracle_pose_top1"),
)
TABLE_II = (
    ("Random choice", "random"),
    ("Detector confidence", "confidence"),
    ("Random, accepted poses", "random_accepted"),
    ("Confidence, accepted", "confidence_accepted"),
    ("Inertial only", "inertial_only"),
    ("Vision only", "vision_only"),
    ("Ours top-1", "ours_top1"),
    ("Oracle selection", "oracle_selection"),
)


def _cell(v: float | None) -> str:
    return "  -  " if v is None else f"{v:5.2f}"


def table(
    title: str,
    rows: tuple[tuple[str, str], ...],
    scores: dict[str, MethodScores],
    unavailable: dict[str, str],
) -> str:
    head = (
        f"{title}\n{'method':<22}{'AP_ADD-S':>9}{'AP_MSSD':>9}{'mAP':>7}  |{'paper':>6}{'':>12}"
        f"  |{'cover':>6}{'recall':>7}{'top-1':>7}"
    )
    lines = [head, "-" * len(head.splitlines()[1])]
    for label, name in rows:
        s = scores.get(name)
        p = PAPER.get(name)
        ours = (s.ap_adds, s.ap_mssd, s.map) if s else (None, None, None)
        paper = p if p else (None, None, None)
        extra = (s.coverage, s.recall, s.top1_success) if s else (None, None, None)
        note = f"   ({unavailable[name]})" if name in unavailable else ""
        lines.append(
            f"{label:<22}{_cell(ours[0]):>9}{_cell(ours[1]):>9}{_cell(ours[2]):>7}  |"
            f"{_cell(paper[0]):>6}{_cell(paper[1]):>6}{_cell(paper[2]):>6}  |"
            f"{_cell(extra[0]):>6}{_cell(extra[1]):>7}{_cell(extra[2]):>7}{note}"
        )
    return "\n".join(lines)


def tables(scores: dict[str, MethodScores], unavailable: dict[str, str]) -> str:
    return "\n\n".join(
        [
            table(
                "Table I: precision of the selected candidates (ours vs paper)",
                TABLE_I,
                scores,
                unavailable,
            ),
            table("Table II: selection strategies", TABLE_II, scores, unavailable),
        ]
    )


def report_dict(
    scores: dict[str, MethodScores],
    unavailable: dict[str, str],
    *,
    protocol: dict[str, Any],
    meta: dict[str, Any],
) -> dict[str, Any]:
    methods = {}
    for name, s in scores.items():
        entry: dict[str, Any] = {m: getattr(s, m) for m in METRICS}
        entry["n_images"] = s.n_images
        entry["precision_adds"] = list(s.precision_adds)
        entry["precision_mssd"] = list(s.precision_mssd)
        entry["ci95"] = {k: list(v) for k, v in s.ci95.items()}
        if name in PAPER:
            entry["paper"] = dict(zip(("ap_adds", "ap_mssd", "map"), PAPER[name], strict=True))
        methods[name] = entry
    return {"methods": methods, "unavailable": unavailable, "protocol": protocol, **meta}


def plot_precision(scores: dict[str, MethodScores], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for key, label in (("precision_adds", "ADD-S"), ("precision_mssd", "MSSD")):
        fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
        for name, s in scores.items():
            ax.plot(THRESHOLDS, getattr(s, key), marker="o", ms=3, label=name)
        ax.set_xlabel(f"{label} threshold (x diameter)")
        ax.set_ylabel("precision of selected candidates")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        path = out_dir / f"{key}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def write_report(
    out_dir: Path, report: dict[str, Any], text: str, scores: dict[str, MethodScores]
) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (out_dir / "tables.txt").write_text(text + "\n")
    plot_precision(scores, out_dir)
