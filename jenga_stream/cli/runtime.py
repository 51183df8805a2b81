"""The runtime options every network-running command shares (``--backend``,
``--precision``, ``--threads``, ``--int8-weights``), and ``jenga-stream export`` (the ONNX
graphs)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from jenga_stream.runtime.choice import Runtime


def add_runtime_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("runtime (chosen once at start-up; docs/runtime.md)")
    g.add_argument(
        "--backend",
        choices=("auto", "torch", "onnxruntime", "openvino"),
        default="auto",
        help="what runs the networks (default auto: the fastest measured for this CPU)",
    )
    g.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16", "int8"),
        default="auto",
        help="network precision (default auto: bf16 only where the CPU runs it natively)",
    )
    g.add_argument("--threads", type=int, default=None, help="network threads (default: cores)")
    g.add_argument(
        "--int8-weights",
        choices=("auto", "8", "7"),
        default="auto",
        help="int8: the graph with 8- or 7-bit weights where a network ships both (the pose "
        "network; default auto: 7 for onnxruntime on a CPU without VNNI, else 8)",
    )


def runtime_from(args: argparse.Namespace, error: type[Exception]) -> Runtime:
    """The runtime the options ask for, printed and applied (torch's threads); a request
    this machine cannot honour raises ``error`` with the reason."""
    from jenga_stream.runtime.choice import RuntimeChoiceError, choose

    try:
        rt = choose(args.backend, args.precision, args.threads, int8_weights=args.int8_weights)
    except RuntimeChoiceError as exc:
        raise error(str(exc)) from None
    rt.apply_threads()
    print(rt.describe(), file=sys.stderr)
    return rt


def add_export_command(sub: argparse._SubParsersAction, func: object) -> None:
    p = sub.add_parser(
        "export",
        help="write the ONNX graphs of the detector and pose weights (the onnxruntime and "
        "openvino backends)",
    )
    p.add_argument("--detector-weights", type=Path, default=None)
    p.add_argument("--pose-weights", type=Path, default=None)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory for the graphs (default: the cache the graph backends read; "
        "with --int8, beside the shipped weights)",
    )
    p.add_argument(
        "--int8",
        action="store_true",
        help="also the static int8 graphs, calibrated on --data's train split",
    )
    p.add_argument("--data", type=Path, default=None, help="with --int8: a dataset root")
    p.add_argument("--calibration-images", type=int, default=48)
    p.set_defaults(func=func)


def cmd_export(args: argparse.Namespace, error: type[Exception]) -> int:
    import json

    from jenga_stream.detector.infer import OUTPUTS, Detector
    from jenga_stream.pose.infer import PoseEstimator
    from jenga_stream.runtime.choice import choose
    from jenga_stream.runtime.engines import WEIGHTS_DIR
    from jenga_stream.runtime.onnx_export import cache_dir, export, graph_name
    from jenga_stream.weights_io import split_record

    if args.int8 and args.data is None:
        raise error("--int8 needs --data: the int8 graphs are calibrated on training crops")
    split = None if args.data is None else args.data / "train"
    if split is not None and not split.is_dir():
        raise error(f"{split} does not exist (jenga-stream generate --split train)")
    torch_fp32 = choose("torch", "fp32")
    try:
        det = Detector(args.detector_weights, runtime=torch_fp32)
        pose = PoseEstimator(args.pose_weights, runtime=torch_fp32)
    except (ValueError, FileNotFoundError) as exc:
        raise error(f"cannot load the networks: {exc}") from None
    w, h = det.config.input_size
    size = pose.config.model.input_size
    out = args.out or cache_dir()
    written = []
    try:
        a = out / graph_name(det.weights_id, "fp32")
        b = out / graph_name(pose.weights_id, "fp32")
        written += [
            export(det.model, a, height=h, width=w, outputs=OUTPUTS),
            export(pose.model, b, height=size, width=size),
        ]
        if args.int8 and split is not None:
            from jenga_stream.runtime.onnx_export import INT8_7BIT
            from jenga_stream.runtime.quantize import (
                KEEP_HEAD,
                SEVEN_BIT,
                calibration_inputs,
                quantize,
            )

            cal = calibration_inputs(
                split,
                detector_size=(w, h),
                resize=det.config.infer.resize,
                crop_size=size,
                images=args.calibration_images,
            )
            shipped = args.detector_weights is None and args.pose_weights is None
            q_out = args.out or (WEIGHTS_DIR if shipped else cache_dir())
            record = split_record(split, len(cal.detector))
            for fp32, weights_id, inputs, role in (
                (a, det.weights_id, cal.detector, "detector"),
                (b, pose.weights_id, cal.pose, "pose"),
            ):
                # (label, 7-bit weights, what runs it)
                if SEVEN_BIT[role]:
                    variants = [
                        ("int8", False, "openvino; onnxruntime with VNNI"),
                        (INT8_7BIT, True, "onnxruntime without VNNI"),
                    ]
                else:
                    variants = [("int8", False, "openvino; onnxruntime")]
                for label, seven_bit, runs_on in variants:
                    q = quantize(
                        fp32,
                        q_out / graph_name(weights_id, label),
                        inputs,
                        reduce_range=seven_bit,
                        keep_head=KEEP_HEAD[role],
                    )
                    meta = {
                        "weights": weights_id,
                        "calibration": {**record, "inputs": sum(len(x) for x in inputs)},
                        "reduce_range": seven_bit,
                        "runs_on": runs_on,
                        "fp32_output_conv": KEEP_HEAD[role],
                    }
                    q.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
                    written.append(q)
    except OSError as exc:
        raise error(f"cannot write the graphs: {exc}") from None
    except ValueError as exc:  # no bricks to calibrate on
        raise error(str(exc)) from None
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0
