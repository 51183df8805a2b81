"""bench/baseline_gate.py: a gate chosen on a split by the paired rule, and one checked."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.predictions import Candidates, write_predictions

BENCH = Path(__file__).resolve().parents[2] / "bench" / "baseline_gate.py"


def _predictions(split: Path, path: Path) -> Path:
    """GT poses with random scores and inlier counts; every fifth pose lifted 0.3 m along
    gravity with fewer inliers, the stray that a stricter gate keeps from inertial only."""
    rng = np.random.default_rng(7)
    rows = []
    for t in iter_split(split):
        keep = np.flatnonzero(t.visib_fract > 0.1)
        translations = t.translations[keep].copy()
        inliers = rng.integers(300, 400, len(keep)).astype(np.float64)
        stray = np.arange(len(keep)) % 5 == 0
        assert t.up_cam is not None
        translations[stray] += 0.3 * t.up_cam
        inliers[stray] = 220.0  # within the default gate (200), below a stricter one
        attrs = {"visib_ratio": t.visib_fract[keep].copy(), "n_inliers": inliers}
        c = Candidates(t.rotations[keep], translations, rng.uniform(0, 1, len(keep)), attrs)
        rows.append(((t.scene_id, t.im_id), c, 0.1))
    write_predictions(path, rows, columns=("visib_ratio", "n_inliers"))
    return path


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(BENCH), *args, "--bootstrap", "200"],
        capture_output=True,
        text=True,
        timeout=300,
    )


def _larger(small_dataset: Path, root: Path, copies: int) -> Path:
    """The fixture's two scenes under ``copies`` times as many scene ids (linked): enough
    images for a coverage lower bound of 0.95 (20 images cannot reach it)."""
    (root / "test").mkdir(parents=True)
    (root / "models").symlink_to(small_dataset / "models")
    scenes = sorted(p for p in (small_dataset / "test").iterdir() if p.is_dir())
    for k in range(copies * len(scenes)):
        (root / "test" / f"{k:06d}").symlink_to(scenes[k % len(scenes)])
    return root


def test_with_too_few_images_the_incumbent_stays(small_dataset: Path, tmp_path: Path) -> None:
    pred = _predictions(small_dataset / "test", tmp_path / "p.csv")
    chosen = _run(f"{small_dataset}:test:{pred}", "--show", "1")
    assert chosen.returncode == 0, chosen.stderr
    assert chosen.stdout.splitlines()[-1] == (
        "choice: inliers>=200 contradicted<=0.2 unexplained<=0.15 "
        "(the incumbent stays: no gate covers enough images)"
    )


def test_a_gate_that_drops_stray_poses_is_chosen_and_checked(
    small_dataset: Path, tmp_path: Path
) -> None:
    data = _larger(small_dataset, tmp_path / "data", 4)  # 80 images: the bound reaches 0.95
    pred = _predictions(data / "test", tmp_path / "p.csv")
    spec = f"{data}:test:{pred}"
    chosen = _run(spec, "--show", "3")
    assert chosen.returncode == 0, chosen.stderr
    choice = chosen.stdout.splitlines()[-1]
    # the default gate (200 inliers) lets the lifted poses through; the choice does not
    assert choice.startswith("choice: inliers>=") and "incumbent stays" not in choice
    assert int(choice.split(">=")[1].split()[0]) > 220
    gate = tmp_path / "g.yaml"
    gate.write_text("min_inliers: 250\n")
    small = f"{small_dataset}:test:{_predictions(small_dataset / 'test', tmp_path / 's.csv')}"
    checked = _run(small, small, "--check", str(gate))
    assert checked.returncode == 0, checked.stderr
    inertial = [line for line in checked.stdout.splitlines() if "inertial_only" in line]
    assert len(inertial) == 3  # each split and pooled
    assert all(float(line.split("paired ")[1].split()[0]) > 0 for line in inertial)
    gate.write_text("min_inlier: 250\n")
    bad = _run(small, "--check", str(gate))
    assert bad.returncode != 0 and "unknown config key 'min_inlier'" in bad.stderr
    assert "Traceback" not in bad.stderr
