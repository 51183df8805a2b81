"""`jenga-stream evaluate` on a generated split: the GT sanity runs and the report."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from jenga_stream.cli import main
from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.predictions import Candidates, write_predictions


def evaluate(data: Path, predictions: str, out: Path, *extra: str) -> int:
    """``jenga-stream evaluate`` in-process; returns the exit status."""
    args = ["evaluate", "--data", str(data), "--predictions", predictions, "--out", str(out)]
    return main([*args, *extra])


def noisy_gt_predictions(
    split: Path, path: Path, seed: int, sigma_m: float, *, with_visibility: bool = False
) -> Path:
    """GT poses of bricks more than 10% visible, translations jittered, random scores
    (and the GT visible fraction as visib_ratio), written as a predictions CSV."""
    rng = np.random.default_rng(seed)
    rows = []
    for t in iter_split(split):
        keep = np.flatnonzero(t.visib_fract > 0.1)
        attrs = {"visib_ratio": t.visib_fract[keep].copy()} if with_visibility else {}
        c = Candidates(
            t.rotations[keep],
            t.translations[keep] + rng.normal(0, sigma_m, (len(keep), 3)),
            rng.uniform(0, 1, len(keep)),
            attrs,
        )
        rows.append(((t.scene_id, t.im_id), c, 0.1))
    write_predictions(path, rows, columns=("visib_ratio",) if with_visibility else ())
    return path


REQUIRED = {"ap_adds", "ap_mssd", "map", "coverage", "recall", "top1_success", "n_images"}


def test_gt_predictions_sanity(small_dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "report"
    assert evaluate(small_dataset, "gt", out, "--split", "test", "--bootstrap", "200") == 0
    text = capsys.readouterr().out
    assert "Table I" in text and "Table II" in text and "0.84" in text  # paper reference column
    report = json.loads((out / "report.json").read_text())
    methods = report["methods"]
    for name in (
        "all_poses",
        "random",
        "confidence",
        "inertial_only",
        "vision_only",
        "ours_top1",
        "ours_top2",
        "ours_top3",
        "oracle_pose_top1",
    ):
        assert set(methods[name]) >= REQUIRED, name
        assert methods[name]["n_images"] == 20
    # GT poses with GT selection: every selection is a graspable brick at its exact pose
    assert methods["oracle_selection"]["map"] == pytest.approx(1.0)
    # GT poses of all bricks, no selection: precision = fraction of graspable bricks
    truths = list(iter_split(small_dataset / "test"))
    fraction = sum(t.graspable.sum() for t in truths) / sum(len(t.graspable) for t in truths)
    assert methods["all_poses"]["precision_adds"] == pytest.approx([fraction] * 10)
    assert methods["all_poses"]["ap_mssd"] == pytest.approx(fraction)
    assert methods["all_poses"]["recall"] == pytest.approx(1.0)
    assert "protocol" in report and report["protocol"]["thresholds_x_diameter"][-1] == 0.5
    for key in ("ci95", "paper"):
        assert key in methods["ours_top1"]
    assert (out / "precision_adds.png").stat().st_size > 1000
    assert (out / "precision_mssd.png").is_file()


def test_bop_only_predictions_score_what_they_can(small_dataset: Path, tmp_path: Path) -> None:
    pred = noisy_gt_predictions(small_dataset / "test", tmp_path / "p.csv", 0, 0.005)
    out = tmp_path / "r"
    assert evaluate(small_dataset, str(pred), out, "--bootstrap", "0") == 0
    report = json.loads((out / "report.json").read_text())
    for name in ("all_poses", "random", "confidence", "inertial_only", "oracle_pose_top1"):
        assert name in report["methods"]
    for name in ("vision_only", "ours_top1"):
        assert "visib_ratio" in report["unavailable"][name]
    # heights came from the dataset's IMU: the highest brick is graspable more often than chance
    assert report["methods"]["inertial_only"]["map"] > report["methods"]["random"]["map"]


def test_wrong_split_predictions_are_refused(small_dataset: Path, tmp_path: Path, capsys) -> None:
    pred = tmp_path / "p.csv"
    write_predictions(pred, [((77, 0), Candidates.empty(), 0.0)])
    pred.write_text(pred.read_text() + "77,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 1000,0.1\n")
    assert evaluate(small_dataset, str(pred), tmp_path / "r") == 2
    assert "refers to no image" in capsys.readouterr().err


def test_the_sweep_says_whether_its_choice_replaces_the_default(
    small_dataset: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    from jenga_stream.evaluation import sweep as sweep_module
    from jenga_stream.evaluation.sweep_verdict import replaces
    from jenga_stream.selection.select import SelectionConfig

    split = small_dataset / "test"
    pred = noisy_gt_predictions(split, tmp_path / "p.csv", 1, 0.003, with_visibility=True)
    real = sweep_module.sweep
    # two configurations instead of the grid: the default and one it should not lose to
    loose = SelectionConfig(steps=("vision",), eps_vis=0.5, max_contradicted=1.0)
    monkeypatch.setattr(
        sweep_module,
        "sweep",
        lambda d, s, p, ranking_of, progress: real(
            d, s, p, [SelectionConfig(), loose], progress=progress
        ),
    )
    out = tmp_path / "sweep"
    args = ["sweep", "--data", str(small_dataset), "--split", "test", "--predictions", str(pred)]
    assert main([*args, "--out", str(out)]) == 0
    verdict = json.loads((out / "best.json").read_text())["versus_default"]
    lo, hi = verdict["ci95"]
    assert lo <= verdict["difference"] <= hi
    covers = (verdict["incumbent_covers"], verdict["challenger_covers"])
    assert verdict["replace_default"] == replaces((lo, hi), *covers)
    captured = capsys.readouterr()
    text = captured.out
    assert "against the default" in text
    assert ("replace the default" in text) == verdict["replace_default"]
    assert "sweep: 2 configurations" in captured.err  # the progress bar
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    assert "configurations" not in capsys.readouterr().err


def test_the_ranking_only_sweep_tries_each_top_tier_of_the_incumbent(
    small_dataset: Path, tmp_path: Path, capsys
) -> None:
    from jenga_stream.evaluation.sweep import ISOLATIONS, TIERS
    from jenga_stream.selection.select import TIER_KEYS

    pred = noisy_gt_predictions(
        small_dataset / "test", tmp_path / "p.csv", 1, 0.003, with_visibility=True
    )
    sel = tmp_path / "sel.yaml"
    sel.write_text("steps: [vision]\neps_vis: 0.5\ntier_m: 0.02\ntier_key: axis\n")
    out = tmp_path / "sweep"
    args = ["sweep", "--data", str(small_dataset), "--split", "test", "--predictions", str(pred)]
    args += ["--out", str(out), "--ranking-only", "--selection", str(sel), "--no-progress"]
    assert main(args) == 0
    with (out / "sweep.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    # the height ranking and each tier (the file has no inlier counts to rank by), then
    # the best of those with each isolation gap
    n_rankings = 1 + len(TIERS) * (len(TIER_KEYS) - 1)
    assert len(rows) == n_rankings + len(ISOLATIONS)
    labels = [r["config"] for r in rows]
    assert not any("by inliers" in lab for lab in labels)
    assert all(lab.startswith("vision eps=0.5 ") for lab in labels)  # the incumbent's steps
    rankings = [r for r in rows if "isolated>" not in r["config"]]
    isolating = [r for r in rows if "isolated>" in r["config"]]
    assert len(rankings) == n_rankings and len(isolating) == len(ISOLATIONS)
    assert sum(" by " not in r["config"] for r in rankings) == 1  # the height ranking
    # the gaps go on the best ranking (sweep.csv is sorted by mAP, ties in run order)
    best = max(rankings, key=lambda r: float(r["map"]))
    assert all(r["config"].startswith(best["config"] + " isolated>") for r in isolating)
    assert "against the default (vision eps=0.5" in capsys.readouterr().out


def test_evaluate_runs_the_selection_it_is_given(
    small_dataset: Path, tmp_path: Path, capsys
) -> None:
    split = small_dataset / "test"
    pred = noisy_gt_predictions(split, tmp_path / "p.csv", 2, 0.003, with_visibility=True)
    sel = tmp_path / "sel.yaml"
    # the paper's literal order, strict: the highest brick or nothing
    sel.write_text("steps: [height_topk, vision]\nprefilter_k: 1\neps_vis: 0.99\n")
    args = ("--split", "test", "--bootstrap", "0")
    assert evaluate(small_dataset, str(pred), tmp_path / "a", *args) == 0
    assert evaluate(small_dataset, str(pred), tmp_path / "b", *args, "--selection", str(sel)) == 0
    a = json.loads((tmp_path / "a" / "report.json").read_text())
    b = json.loads((tmp_path / "b" / "report.json").read_text())
    assert "'eps_vis': 0.99" in b["protocol"]["ours"] and "default" not in b["protocol"]["ours"]
    assert "the default config" in a["protocol"]["ours"]
    assert b["methods"]["ours_top1"]["coverage"] < a["methods"]["ours_top1"]["coverage"]
    # the baselines that do not use "ours" are the same
    assert b["methods"]["random"] == a["methods"]["random"]
    capsys.readouterr()
    sel.write_text("eps_vis: 2\n")
    assert evaluate(small_dataset, str(pred), tmp_path / "c", *args, "--selection", str(sel)) == 2
    assert "eps_vis is a visibility ratio" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_the_pose_gate_follows_the_selection_and_can_be_given(
    small_dataset: Path, tmp_path: Path, capsys
) -> None:
    split = small_dataset / "test"
    rng = np.random.default_rng(5)
    rows = []
    for t in iter_split(split):
        keep = np.flatnonzero(t.visib_fract > 0.1)
        attrs = {
            "visib_ratio": t.visib_fract[keep].copy(),
            "n_inliers": rng.integers(50, 400, len(keep)).astype(np.float64),
        }
        c = Candidates(t.rotations[keep], t.translations[keep], rng.uniform(0, 1, len(keep)), attrs)
        rows.append(((t.scene_id, t.im_id), c, 0.1))
    pred = tmp_path / "p.csv"
    write_predictions(pred, rows, columns=("visib_ratio", "n_inliers"))
    args = ("--split", "test", "--bootstrap", "0")
    gate = tmp_path / "gate.yaml"
    gate.write_text("min_inliers: 395\n")  # almost no pose passes
    # the same images as a split generated with the paper preset
    paper = tmp_path / "paper"
    (paper / "test").mkdir(parents=True)
    (paper / "models").symlink_to(small_dataset / "models")
    for scene in (p for p in split.iterdir() if p.is_dir()):
        (paper / "test" / scene.name).symlink_to(scene)
    record = json.loads((split / "generation_config.json").read_text())
    (paper / "test" / "generation_config.json").write_text(
        json.dumps({**record, "preset": "paper"})
    )
    assert evaluate(small_dataset, str(pred), tmp_path / "a", *args) == 0
    assert evaluate(paper, str(pred), tmp_path / "b", *args) == 0
    assert evaluate(small_dataset, str(pred), tmp_path / "c", *args, "--pose-gate", str(gate)) == 0
    # the gate follows the scenes, not the selection; --pose-gate overrides
    assert evaluate(small_dataset, str(pred), tmp_path / "s", *args, "--selection", "paper") == 0
    assert evaluate(paper, str(pred), tmp_path / "o", *args, "--pose-gate", "default") == 0
    a, b, c, s, o = (json.loads((tmp_path / d / "report.json").read_text()) for d in "abcso")
    assert s["protocol"]["pose_gate"] == a["protocol"]["pose_gate"]
    assert o["protocol"]["pose_gate"] == a["protocol"]["pose_gate"]
    assert b["protocol"]["pose_gate_from"] == "the split's preset 'paper'"
    assert (
        "pose gate (the split's preset 'paper'): n_inliers >= 300"
        in (tmp_path / "b" / "tables.txt").read_text()
    )
    assert a["protocol"]["pose_gate"] == {
        "min_inliers": 200,
        "max_contradicted": 0.2,
        "max_unexplained": 0.15,
    }
    assert b["protocol"]["pose_gate"]["min_inliers"] == 300  # the paper preset's gate
    assert c["protocol"]["pose_gate"]["min_inliers"] == 395
    assert "n_inliers >= 395" in c["protocol"]["pose_hypotheses"]
    # the gate moves the ablation rows, not the paper's own baselines nor ours
    assert c["methods"]["inertial_only"]["coverage"] < a["methods"]["inertial_only"]["coverage"]
    assert c["methods"]["confidence"] == a["methods"]["confidence"]
    assert c["methods"]["ours_top1"] == a["methods"]["ours_top1"]
    capsys.readouterr()
    gate.write_text("min_inlier: 300\n")
    assert evaluate(small_dataset, str(pred), tmp_path / "d", *args, "--pose-gate", str(gate)) == 2
    assert "unknown config key 'min_inlier'" in capsys.readouterr().err
    gate.write_text("max_unexplained: 2\n")
    assert evaluate(small_dataset, str(pred), tmp_path / "f", *args, "--pose-gate", str(gate)) == 2
    assert "max_unexplained must be in [0, 1]" in capsys.readouterr().err
    assert evaluate(small_dataset, str(pred), tmp_path / "e", *args, "--pose-gate", "papr") == 2
    assert "unknown pose gate 'papr'" in capsys.readouterr().err
    assert not any((tmp_path / d).exists() for d in "def")
