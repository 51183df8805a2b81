"""``evaluate``, ``predict``, ``sweep``, ``evaluate-pose``, ``evaluate-detector``: scores on a
split."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from jenga_stream.cli.errors import UserError
from jenga_stream.cli.runtime import add_runtime_options, runtime_from
from jenga_stream.cli.selection import (
    add_pose_gate_option,
    add_selection_option,
    pose_gate_from_args,
    selection_from_args,
)

if TYPE_CHECKING:
    from jenga_stream.pose.infer import PoseEstimator
    from jenga_stream.runtime.choice import Runtime


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score pose hypotheses + selection (Tables I and II)")
    p.add_argument("--data", type=Path, required=True, help="BOP dataset root")
    p.add_argument("--split", default="test")
    p.add_argument(
        "--predictions",
        required=True,
        help="predictions CSV (BOP results columns + extras), or 'gt'",
    )
    p.add_argument("--out", type=Path, required=True, help="report directory")
    p.add_argument("--seed", type=int, default=0, help="random strategy and bootstrap seed")
    p.add_argument("--bootstrap", type=int, default=1000, help="resamples for the 95%% intervals")
    add_selection_option(p, 'the selection the "ours" rows run (no other row depends on it)')
    add_pose_gate_option(p)
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from jenga_stream.evaluation.report import report_dict, tables, write_report
    from jenga_stream.evaluation.run import evaluate_split

    if not (args.data / args.split).is_dir():
        raise UserError(f"{args.data / args.split} does not exist")
    if args.bootstrap < 0:
        raise UserError("--bootstrap must be >= 0")
    selection = selection_from_args(args, UserError)
    gate, gate_source = pose_gate_from_args(args, args.data / args.split, UserError)
    try:
        scores, unavailable, meta = evaluate_split(
            args.data,
            args.split,
            args.predictions,
            seed=args.seed,
            bootstrap=args.bootstrap,
            selection=selection,
            gate=gate,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    text = tables(scores, unavailable)
    text += f"\n\nThe ablation rows' pose gate ({gate_source}): {gate.describe()}\n"
    protocol = {**meta.pop("protocol"), "pose_gate_from": gate_source}
    report = report_dict(scores, unavailable, protocol=protocol, meta=meta)
    write_report(args.out, report, text, scores)
    print(text)
    print(f"report: {args.out / 'report.json'}")
    return 0


def _add_pose_refinement(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--soft-refine",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="refine each PnP pose on soft-decoded codes (pose/refine.py; default on)",
    )
    p.add_argument(
        "--depth-correction",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="correct each pose's depth from its mask area (pose/depth.py; default off)",
    )


def _pose_estimator(
    weights: Path | None, args: argparse.Namespace, runtime: Runtime
) -> PoseEstimator:
    """The pose stage with the refinements the command line asks for."""
    from jenga_stream.pose.infer import PoseEstimator

    return PoseEstimator.with_refinements(
        weights, soft=args.soft_refine, area=args.depth_correction, runtime=runtime
    )


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="run the pipeline over a BOP split -> predictions CSV")
    p.add_argument("--data", type=Path, required=True, help="BOP dataset root")
    p.add_argument("--split", default="test")
    p.add_argument("--out", type=Path, required=True, help="predictions CSV to write")
    p.add_argument("--limit", type=int, default=None, help="the first N images only")
    p.add_argument("--detector-weights", type=Path, default=None)
    p.add_argument("--pose-weights", type=Path, default=None)
    _add_pose_refinement(p)
    add_runtime_options(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_predict)

    s = sub.add_parser("sweep", help="choose the selection composition/thresholds by mAP")
    s.add_argument("--data", type=Path, required=True, help="BOP dataset root")
    s.add_argument("--split", default="val")
    s.add_argument("--predictions", type=Path, required=True, help="CSV from `predict`")
    s.add_argument("--out", type=Path, required=True, help="directory for sweep.md/.csv/.png")
    add_selection_option(s, "the incumbent the choice is compared with")
    s.add_argument(
        "--ranking-only",
        action="store_true",
        help="sweep only the ranking of the incumbent's survivors: each top tier (its depth "
        "and key, SelectionConfig.tier_m / tier_key) and the height ranking, then the best "
        "of those with each isolation gap (isolation_m); minutes where the full sweep "
        "takes hours",
    )
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=_cmd_sweep)


def _cmd_predict(args: argparse.Namespace) -> int:
    from jenga_stream.detector.infer import Detector
    from jenga_stream.pipeline import Pipeline
    from jenga_stream.predict import predict_split

    split_dir = args.data / args.split
    if not split_dir.is_dir():
        raise UserError(f"{split_dir} does not exist")
    rt = runtime_from(args, UserError)
    try:
        pose = _pose_estimator(args.pose_weights, args, rt)
        pipeline = Pipeline(Detector(args.detector_weights, runtime=rt), pose)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    with pipeline:  # its decoding threads stop with the command
        summary = predict_split(
            split_dir, args.out, pipeline, limit=args.limit, progress=not args.no_progress
        )
    print(
        f"wrote {summary['rows']} hypotheses for {summary['images']} images to {args.out} "
        f"({summary['ms_per_frame_p50']:.0f} ms/frame p50; weights {pipeline.versions})"
    )
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from jenga_stream.evaluation.sweep import best, sweep
    from jenga_stream.evaluation.sweep_report import write_sweep
    from jenga_stream.evaluation.sweep_verdict import versus_default

    if not (args.data / args.split).is_dir():
        raise UserError(f"{args.data / args.split} does not exist")
    incumbent = selection_from_args(args, UserError)
    try:
        results = sweep(
            args.data,
            args.split,
            args.predictions,
            ranking_of=incumbent if args.ranking_only else None,
            progress=not args.no_progress,
        )
        verdict = versus_default(
            args.data, args.split, args.predictions, best(results)[0], incumbent
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    chosen = write_sweep(args.out, results, verdict)
    print((args.out / "sweep.md").read_text())
    print(f"best: {chosen['label']} (mAP {chosen['map']:.3f}, coverage {chosen['coverage']:.3f})")
    lo, hi = verdict["ci95"]
    cover = {
        k: f"coverage {verdict[k + '_coverage']:.3f}"
        + ("" if verdict[k + "_covers"] else " (too few images)")
        for k in ("incumbent", "challenger")
    }
    print(
        f"against the default ({verdict['incumbent']}, mAP {verdict['incumbent_map']:.3f}, "
        f"{cover['incumbent']}; the choice: {cover['challenger']}): "
        f"{verdict['difference']:+.3f}, paired 95% CI {lo:+.3f} to {hi:+.3f}: "
        + ("replace the default" if verdict["replace_default"] else "keep the default")
    )
    return 0


def _add_evaluate_networks(sub: argparse._SubParsersAction) -> None:
    v = sub.add_parser("evaluate-pose", help="pose accuracy per brick (GT or detector boxes)")
    v.add_argument("--data", type=Path, required=True)
    v.add_argument("--split", default="test")
    v.add_argument("--boxes", choices=("gt", "detector"), default="gt")
    v.add_argument("--out", type=Path, required=True, help="JSON file to write")
    v.add_argument("--weights", type=Path, default=None, help="default: the shipped pose weights")
    v.add_argument("--limit", type=int, default=None, help="evaluate the first N bricks only")
    _add_pose_refinement(v)
    add_runtime_options(v)
    v.set_defaults(func=_cmd_evaluate_pose)

    e = sub.add_parser("evaluate-detector", help="COCO AP of the detector on a split")
    e.add_argument("--data", type=Path, required=True)
    e.add_argument("--split", default="test")
    e.add_argument("--out", type=Path, required=True, help="JSON file to write")
    e.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    add_runtime_options(e)
    e.set_defaults(func=_cmd_evaluate_detector)


def _cmd_evaluate_pose(args: argparse.Namespace) -> int:
    import json

    from jenga_stream.pose.evaluate import evaluate_pose

    if not (args.data / args.split).is_dir():
        raise UserError(f"{args.data / args.split} does not exist")
    rt = runtime_from(args, UserError)
    try:
        estimator = _pose_estimator(args.weights, args, rt)
        detect = None
        if args.boxes == "detector":
            from jenga_stream.detector.infer import Detector

            detect = Detector(runtime=rt)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    with estimator:
        result = evaluate_pose(args.data, args.split, estimator, detect, limit=args.limit)
    result["runtime"] = rt.to_dict()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


def _cmd_evaluate_detector(args: argparse.Namespace) -> int:
    import json

    from jenga_stream.detector.data import load_rgb, read_split
    from jenga_stream.detector.evaluate import coco_scores
    from jenga_stream.detector.infer import Detector

    split_dir = args.data / args.split
    if not split_dir.is_dir():
        raise UserError(f"{split_dir} does not exist")
    rt = runtime_from(args, UserError)
    try:
        det = Detector(args.weights, runtime=rt)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    items = read_split(split_dir)
    scores = coco_scores(
        lambda it: det.raw(load_rgb(it.path)), items, score_threshold=det.score_threshold
    )
    result = {
        **scores,
        "weights": det.weights_id,
        "data": str(split_dir),
        "runtime": rt.to_dict(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


def add_evaluation_commands(sub: argparse._SubParsersAction) -> None:
    _add_evaluate(sub)
    _add_predict(sub)
    _add_evaluate_networks(sub)
