"""bench/paired_predictions.py: two predictions files of one split, paired, under a selection."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.predictions import Candidates, write_predictions

BENCH = Path(__file__).resolve().parents[2] / "bench" / "paired_predictions.py"


def _predictions(split: Path, path: Path, shift_m: float) -> Path:
    """Every brick at least 10% visible at its GT pose, moved by ``shift_m`` along x."""
    rows = []
    for t in iter_split(split):
        keep = np.flatnonzero(t.visib_fract > 0.1)
        translations = t.translations[keep] + [shift_m, 0.0, 0.0]
        attrs = {"visib_ratio": t.visib_fract[keep].copy(), "n_inliers": np.full(len(keep), 300.0)}
        c = Candidates(t.rotations[keep], translations, np.ones(len(keep)), attrs)
        rows.append(((t.scene_id, t.im_id), c, 0.1))
    write_predictions(path, rows, columns=("visib_ratio", "n_inliers"))
    return path


def _difference(*args: str) -> float:
    out = subprocess.run(
        [sys.executable, str(BENCH), *args, "--bootstrap", "100"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return float(re.findall(r"A - B: ([+-][0-9.]+)", out.stdout)[-1])


def test_the_better_file_reads_higher_under_any_selection(
    small_dataset: Path, tmp_path: Path
) -> None:
    split = small_dataset / "test"
    exact = _predictions(split, tmp_path / "exact.csv", 0.0)
    off = _predictions(split, tmp_path / "off.csv", 0.06)  # 0.2 d: past half the thresholds
    height = tmp_path / "height.yaml"
    height.write_text("tier_m: 0\n")
    assert _difference(str(small_dataset), "test", str(exact), str(exact)) == 0.0
    assert _difference(str(small_dataset), "test", str(exact), str(off)) > 0.1
    by_height = [str(small_dataset), "test", str(off), str(exact), "--selection", str(height)]
    assert _difference(*by_height) < -0.1


def test_a_bad_selection_is_named(small_dataset: Path, tmp_path: Path) -> None:
    pred = _predictions(small_dataset / "test", tmp_path / "p.csv", 0.0)
    bad = tmp_path / "bad.yaml"
    bad.write_text("tier_mm: 0\n")
    out = subprocess.run(
        [sys.executable, str(BENCH), str(small_dataset), "test", str(pred), str(pred)]
        + ["--selection", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0 and "tier_mm" in out.stderr
