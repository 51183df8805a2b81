"""``train detector`` and ``train pose``."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from jenga_stream.cli.errors import UserError

if TYPE_CHECKING:
    from jenga_stream.detector.config import InferenceConfig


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
    p.add_argument(
        "--camera-effects",
        type=Path,
        default=None,
        metavar="FILE",
        help="YAML / JSON of camera effects (the generator's `sensor` section: exposure, "
        "white balance, defocus, motion blur, noise, JPEG) applied to training samples "
        "(default: none; docs/dataset.md)",
    )
    p.add_argument(
        "--p-camera",
        type=float,
        default=None,
        help="with --camera-effects: the share of samples they apply to (default 0.5)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=func)
    return p


def _camera(args: argparse.Namespace) -> dict[str, Any]:
    """The train config's ``camera`` and ``p_camera`` from the command line (empty: none)."""
    from jenga_stream.synth.config import GeneratorConfig
    from jenga_stream.synth.overrides import ConfigError, apply_overrides, load_overrides

    out: dict[str, Any] = {}
    if args.p_camera is not None:
        if args.camera_effects is None:
            raise UserError("--p-camera needs --camera-effects")
        if not 0.0 <= args.p_camera <= 1.0:
            raise UserError("--p-camera must be in [0, 1]")
        out["p_camera"] = args.p_camera
    if args.camera_effects is not None:
        try:
            fields = load_overrides(args.camera_effects)
            camera = apply_overrides(GeneratorConfig(), {"sensor": fields}).sensor
        except ConfigError as exc:
            raise UserError(f"{args.camera_effects}: {exc}") from None
        if not camera.active:
            raise UserError(f"{args.camera_effects}: sets no camera effect")
        out["camera"] = camera
    return out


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
    given = {k: v for k, v in changes.items() if v is not None} | _camera(args)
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

    from jenga_stream.pose.config import PoseConfig
    from jenga_stream.pose.train import train_pose

    cfg = PoseConfig()
    train: dict[str, object] = _camera(args)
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
        replace(cfg.model, amodal=bool(args.amodal)),
        replace(cfg.train, **train),  # type: ignore[arg-type]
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


def add_train_commands(sub: argparse._SubParsersAction) -> None:
    _add_train(sub)
