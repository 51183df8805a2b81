"""The ``jenga-stream`` command line. Thin: parse, build a job, call the library."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

# Before torch/OpenMP load anywhere: busy-waiting threads cost 5-7x on 2 cores.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


from jenga_stream.cli_runtime import (  # imports nothing heavy
    add_export_command,
    add_runtime_options,
    cmd_export,
    runtime_from,
)
from jenga_stream.cli_stream import StreamError  # imports nothing heavy

if TYPE_CHECKING:
    from jenga_stream.detector.config import InferenceConfig
    from jenga_stream.pose.infer import PoseEstimator
    from jenga_stream.runtime.choice import Runtime


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected i/N such as 0/4, got {text!r}") from None
    return i, n


def _add_generate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="render a split of the synthetic stacked-brick benchmark")
    p.add_argument("--out", type=Path, required=True, help="dataset root (BOP layout)")
    p.add_argument("--split", choices=("train", "val", "test"), required=True)
    p.add_argument("--images", type=int, required=True, help="images in the whole split")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard", type=_shard, default=(0, 1), help="i/N: this machine's part")
    p.add_argument("--workers", type=int, default=1, help="rendering processes")
    p.add_argument(
        "--views-per-scene", type=int, default=None, help="images per stack (default 10)"
    )
    p.add_argument(
        "--object-size-mm",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="a cuboid other than the NF brick",
    )
    p.add_argument(
        "--object-mesh", type=Path, default=None, help="a PLY/OBJ mesh in millimetres as the object"
    )
    p.add_argument("--preview", type=Path, default=None, help="also write a contact sheet PNG")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_generate)

    q = sub.add_parser("preview", help="contact sheet of a generated split")
    q.add_argument("--data", type=Path, required=True)
    q.add_argument("--split", default="test")
    q.add_argument("--out", type=Path, required=True, help="PNG to write")
    q.add_argument("--count", type=int, default=8)
    q.set_defaults(func=_cmd_preview)


def _cmd_generate(args: argparse.Namespace) -> int:
    from jenga_stream.dataset.generate import GenerateJob, generate
    from jenga_stream.dataset.preview import write_contact_sheet
    from jenga_stream.objects import cuboid_model, load_mesh_model
    from jenga_stream.synth.config import GeneratorConfig

    if args.object_size_mm is not None and args.object_mesh is not None:
        raise UserError("give --object-size-mm or --object-mesh, not both")
    if args.object_mesh is not None:
        model = load_mesh_model(args.object_mesh)
    elif args.object_size_mm is not None:
        if min(args.object_size_mm) <= 10:
            raise UserError(f"--object-size-mm {args.object_size_mm}: sides must exceed 10 mm")
        model = cuboid_model(tuple(s / 1000.0 for s in args.object_size_mm), name="cuboid")
    else:
        model = cuboid_model()
    config = GeneratorConfig()
    if args.views_per_scene is not None:
        if args.views_per_scene < 1:
            raise UserError("--views-per-scene must be at least 1")
        config = replace(
            config, camera=replace(config.camera, views_per_scene=args.views_per_scene)
        )
    try:
        job = GenerateJob(
            out=args.out,
            split=args.split,
            images=args.images,
            seed=args.seed,
            shard=args.shard,
            workers=args.workers,
            config=config,
            object_source=dict(model.source),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    summary = generate(job, progress=not args.no_progress)
    rate = summary.images / summary.seconds if summary.seconds > 0 else float("nan")
    print(
        f"wrote {summary.images} images in {summary.scenes} scenes to {args.out / args.split} "
        f"({rate:.2f} images/s; {summary.skipped_scenes} complete scenes skipped)"
    )
    if args.preview is not None:
        print(f"contact sheet: {write_contact_sheet(args.out / args.split, args.preview)}")
    return 0


def _cmd_preview(args: argparse.Namespace) -> int:
    from jenga_stream.dataset.preview import write_contact_sheet

    split_dir = args.data / args.split
    if not split_dir.is_dir():
        raise UserError(f"{split_dir} does not exist; generate it first")
    print(f"contact sheet: {write_contact_sheet(split_dir, args.out, count=args.count)}")
    return 0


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
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from jenga_stream.evaluation.report import report_dict, tables, write_report
    from jenga_stream.evaluation.run import evaluate_split

    if not (args.data / args.split).is_dir():
        raise UserError(f"{args.data / args.split} does not exist")
    if args.bootstrap < 0:
        raise UserError("--bootstrap must be >= 0")
    try:
        scores, unavailable, meta = evaluate_split(
            args.data, args.split, args.predictions, seed=args.seed, bootstrap=args.bootstrap
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    text = tables(scores, unavailable)
    report = report_dict(scores, unavailable, protocol=meta.pop("protocol"), meta=meta)
    write_report(args.out, report, text, scores)
    print(text)
    print(f"report: {args.out / 'report.json'}")
    return 0


def _add_pose_refinement(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--soft-refine",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="refine each PnP pose on soft-decoded codes (pose/soft.py; default on)",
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
    from jenga_stream.evaluation.sweep import best, sweep, versus_default, write_sweep

    if not (args.data / args.split).is_dir():
        raise UserError(f"{args.data / args.split} does not exist")
    try:
        results = sweep(args.data, args.split, args.predictions)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    verdict = versus_default(args.data, args.split, args.predictions, best(results)[0])
    chosen = write_sweep(args.out, results, verdict)
    print((args.out / "sweep.md").read_text())
    print(f"best: {chosen['label']} (mAP {chosen['map']:.3f}, coverage {chosen['coverage']:.3f})")
    lo, hi = verdict["ci95"]
    print(
        f"against the default ({verdict['incumbent']}, mAP {verdict['incumbent_map']:.3f}): "
        f"{verdict['difference']:+.3f}, paired 95% CI {lo:+.3f} to {hi:+.3f}: "
        + ("replace the default" if verdict["replace_default"] else "keep the default")
    )
    return 0


def _train_parser(
    nets: argparse._SubParsersAction, name: str, help_text: str, func: object
) -> argparse.ArgumentParser:
    """The arguments every ``train <network>`` command shares."""
    p = nets.add_parser(name, help=help_text)
    p.add_argument(
        "--data", type=Path, required=True, help="dataset root with train and val splits"
    )
    p.add_argument("--out", type=Path, required=True, help="weights file to write (.pt)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=func)
    return p


def _epochs(args: argparse.Namespace) -> int | None:
    if args.epochs is not None and args.epochs < 1:
        raise UserError("--epochs must be at least 1")
    return args.epochs


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a network on a generated dataset")
    nets = p.add_subparsers(dest="network", required=True)
    d = _train_parser(nets, "detector", "the CenterNet-style brick detector", _cmd_train_detector)
    d.add_argument("--max-train-images", type=int, default=None)
    d.add_argument(
        "--anchor",
        choices=("visible", "centre"),
        default=None,
        help="where peaks are trained: the box centre, or a visible pixel of the brick when "
        "the centre is on something else (default: visible; docs/detector.md)",
    )
    d.add_argument("--init", type=Path, default=None, help="fine-tune from these weights")
    d.add_argument("--lr", type=float, default=None, help="peak learning rate (default 2e-3)")
    d.add_argument(
        "--giou-weight",
        type=float,
        default=None,
        help="weight of the box GIoU loss beside the L1 terms (default 5; 0: L1 only)",
    )
    d.add_argument(
        "--input-size",
        default=None,
        metavar="WxH",
        help="the size frames are resized to at run time, written into the weights with the "
        "threshold chosen there (multiples of 32; default: the training size 512x384; the "
        "shipped weights: 576x448, docs/detector.md). On a finished run only that step runs",
    )
    d.add_argument(
        "--ema-decay",
        type=float,
        default=None,
        help="validate and ship a moving average of the weights with this decay "
        "(e.g. 0.999; default 0: the raw weights; docs/detector.md)",
    )
    q = _train_parser(nets, "pose", "the ZebraPose-style RoI pose network", _cmd_train_pose)
    q.add_argument("--max-instances", type=int, default=None)
    q.add_argument("--init", type=Path, default=None, help="fine-tune from these weights")
    q.add_argument("--lr", type=float, default=None, help="peak learning rate (default 2e-3)")
    q.add_argument(
        "--amodal",
        action="store_true",
        help="add the amodal-mask output and train the codes on the hidden part of each "
        "brick too (docs/pose.md)",
    )
    q.add_argument(
        "--hidden-code-weight",
        type=float,
        default=None,
        help="with --amodal: weight of the code loss on hidden cells (default 0.5)",
    )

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


def _input_size(text: str) -> InferenceConfig:
    from jenga_stream.detector.config import InferenceConfig

    try:
        return InferenceConfig.parse(text)
    except ValueError as exc:
        raise UserError(f"--input-size {text!r}: want WxH, multiples of 32 ({exc})") from None


def _cmd_train_detector(args: argparse.Namespace) -> int:
    from jenga_stream.detector.config import DetectorConfig
    from jenga_stream.detector.train import train_detector, with_epochs

    cfg = DetectorConfig()
    if (epochs := _epochs(args)) is not None:
        cfg = with_epochs(cfg, epochs)
    if args.lr is not None and not args.lr > 0:
        raise UserError("--lr must be positive")
    if args.giou_weight is not None and args.giou_weight < 0:
        raise UserError("--giou-weight must be >= 0")
    if args.ema_decay is not None and not 0 <= args.ema_decay < 1:
        raise UserError("--ema-decay must be in [0, 1)")
    changes = {
        "anchor": args.anchor,
        "lr": args.lr,
        "giou_weight": args.giou_weight,
        "ema_decay": args.ema_decay,
    }
    given = {k: v for k, v in changes.items() if v is not None}
    cfg = replace(cfg, train=replace(cfg.train, **given))
    if args.input_size is not None:
        cfg = replace(cfg, infer=_input_size(args.input_size))
    try:
        result = train_detector(
            args.data,
            args.out,
            cfg,
            progress=not args.no_progress,
            max_train_images=args.max_train_images,
            init=args.init,
        )
    except (ValueError, PermissionError) as exc:  # PermissionError: the anchor cache
        raise UserError(str(exc)) from None
    print(f"best val AP {result['best_val_ap']:.3f}; weights {result['weights']}")
    return 0


def _cmd_train_pose(args: argparse.Namespace) -> int:
    from dataclasses import replace as _replace

    from jenga_stream.pose.config import PoseConfig
    from jenga_stream.pose.train import train_pose

    cfg = PoseConfig()
    train: dict[str, object] = {}
    if (epochs := _epochs(args)) is not None:
        train["epochs"] = epochs
    if args.lr is not None:
        if not args.lr > 0:
            raise UserError("--lr must be positive")
        train["lr"] = args.lr
    if args.hidden_code_weight is not None:
        if not args.amodal:
            raise UserError("--hidden-code-weight needs --amodal")
        if not args.hidden_code_weight >= 0:
            raise UserError("--hidden-code-weight must not be negative")
        train["hidden_code_weight"] = args.hidden_code_weight
    cfg = PoseConfig(
        _replace(cfg.model, amodal=bool(args.amodal)),
        _replace(cfg.train, **train),  # type: ignore[arg-type]
    )
    try:
        result = train_pose(
            args.data,
            args.out,
            cfg,
            max_instances=args.max_instances,
            progress=not args.no_progress,
            init=args.init,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(f"best val score {result['best']:.3f}; weights {result['weights']}")
    return 0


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jenga-stream", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_generate(sub)
    _add_evaluate(sub)
    _add_predict(sub)
    _add_train(sub)
    from jenga_stream.cli_recover import add_recover_command
    from jenga_stream.cli_stream import add_stream_commands

    add_stream_commands(sub)
    add_recover_command(sub)
    add_export_command(sub, lambda args: cmd_export(args, UserError))
    return parser


def _one_line(text: str) -> str:
    """A multi-line message (e.g. a list of topics) as the one line an error gets."""
    parts = [p.strip() for p in text.splitlines() if p.strip()]
    out = parts[0] if parts else ""
    for p in parts[1:]:
        out += (" " if out.endswith((":", ".")) else "; ") + p
    return out


def _warning_line(message: Warning | str, category: type[Warning], *_: object, **__: object) -> str:
    return f"jenga-stream: warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    warnings.formatwarning = _warning_line  # one line on stderr, no source excerpt
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (UserError, StreamError, FileExistsError, FileNotFoundError) as exc:
        print(f"jenga-stream {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"jenga-stream {args.command}: interrupted; complete scenes are kept", file=sys.stderr
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
