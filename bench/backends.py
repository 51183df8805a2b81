"""The networks and the whole pipeline on every backend and precision this machine has,
side by side in one run; and what ``auto`` picks here.

    python bench/backends.py --data DATA/test [--frames 12] [--rounds 3] [--emulated]
        [--only torch:fp32,openvino:int8,...]

Prints the CPU (model, the flags avx2 avx512f avx512_bf16 amx_bf16 amx_int8, oneDNN's cap
if set) and the runtime ``auto`` chooses, then for each runtime: the detector network
per frame (576x448, uint8 in, logits out), the pose network for 40 RoI crops (128 px),
and the whole pipeline per 640x480 frame at 30-40 visible bricks (detect, pose network,
PnP and masks, visibility, select; each frame warmed up once). ``--rounds``: the
runtimes take turns, round by round, so that a busy spell of the machine falls on all
of them; p50 / p90 are over every timed call. bf16 where the CPU only emulates it is
left out unless ``--emulated`` (it is 5-10x slower there). An int8 runtime's row names
the pose graph it runs (``w8`` / ``w7``: 8- or 7-bit weights, runtime/quantize.py); the
pose graph it does not run is timed beside it, on the same crops (``other pose graph``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from frames import crowded_frames, p50_p90

from jenga_stream.detector.data import resize_for_network
from jenga_stream.detector.infer import Detector
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pipeline import Pipeline
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import crop
from jenga_stream.runtime.choice import SUPPORTED, Runtime, available, choose
from jenga_stream.runtime.cpu import probe
from jenga_stream.runtime.engines import (
    GRAPH_ENGINES,
    Engine,
    OpenVinoEngine,
    OrtEngine,
    int8_graph,
    weight_bits,
)

REPORTED_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_int8")
STAGES = ("detect", "pose_network", "pnp_and_masks", "visibility", "select", "total")


def runtimes(emulated: bool, only: str | None) -> list[Runtime]:
    if only:
        specs = [tuple(s.split(":")) for s in only.split(",")]
        return [choose(b, p) for b, p in specs]
    out = []
    for backend, precisions in SUPPORTED.items():
        if not available(backend):
            continue
        for precision in precisions:
            try:
                rt = choose(backend, precision)
            except ValueError as exc:  # e.g. no int8 graph for these weights
                print(f"# {backend} {precision}: skipped ({exc})")
                continue
            if rt.emulated and not emulated:
                print(f"# {backend} {precision}: skipped (emulated here; --emulated times it)")
                continue
            out.append(rt)
    return out


def pose_weight_bits(pose: PoseEstimator) -> int | None:
    """7 or 8: the weights of the int8 graph the pose network runs; None for no int8 graph."""
    engine = pose.engine
    if not isinstance(engine, (OrtEngine, OpenVinoEngine)) or ".int8" not in engine.graph.name:
        return None
    return weight_bits(engine.graph)


def other_pose_graph(rt: Runtime, pose: PoseEstimator) -> Engine | None:
    """The engine of the int8 pose graph ``rt`` does not run (8- or 7-bit weights), if the
    weights have one."""
    bits = pose_weight_bits(pose)
    other = None if bits is None else int8_graph(pose.weights_id, seven_bit=bits == 8)
    if other is None or weight_bits(other) == bits:
        return None
    return GRAPH_ENGINES[rt.backend](other, rt.threads)


def label(rt: Runtime, pose: PoseEstimator) -> str:
    """``backend precision``, and for int8 which pose graph ran: w8 or w7 weights."""
    bits = pose_weight_bits(pose)
    return f"{rt.backend} {rt.precision}" + ("" if bits is None else f" w{bits}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a BOP split directory")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--rois", type=int, default=40)
    p.add_argument("--emulated", action="store_true", help="also time emulated bf16")
    p.add_argument("--only", default=None, help="backend:precision,... to time")
    args = p.parse_args()
    cpu = probe()
    flags = {f: ("yes" if cpu.has(f) else "no") for f in REPORTED_FLAGS}
    print(
        f"# CPU: {cpu.model}, {cpu.cores} cores; " + ", ".join(f"{k} {v}" for k, v in flags.items())
    )
    print(
        f"# torch kernels {cpu.torch_capability}; oneDNN cap {cpu.onednn_max_isa or 'none'}; "
        f"bf16 {'native' if cpu.native_bf16 else 'emulated'}; kind {cpu.kind}"
    )
    print("# auto picks: " + choose().describe())
    frames = crowded_frames(args.data, args.frames)
    vis = [f.visible_bricks for f in frames]
    print(f"# {len(frames)} frames of {args.data}, {min(vis)}-{max(vis)} visible bricks")
    chosen = runtimes(args.emulated, args.only)
    built = []
    for rt in chosen:
        det, pose = Detector(runtime=rt), PoseEstimator(runtime=rt)
        built.append((rt, det, pose, Pipeline(det, pose), other_pose_graph(rt, pose)))
    # the pose network's input: crops around the detections of the first frame, repeated
    det0 = built[0][1]
    first = frames[0].rgb
    boxes = det0(first).xyxy
    rois = [RoI.around(boxes[i % len(boxes)]) for i in range(args.rois)]
    crops = np.stack([crop(first, r, 128) for r in rois])
    net_frames = [
        resize_for_network(f.rgb, det0.config.input_size, det0.config.infer.resize)[0][None]
        for f in frames
    ]
    times: dict[str, dict[str, list[float]]] = {}
    dets: dict[str, list[int]] = {}
    for _rt, det, pose, pipe, other in built:  # warm-up: every shape once
        for x in net_frames[:2]:
            det.engine(x)
        pose.engine(crops)
        if other is not None:
            other(crops)
        for f in frames:
            pipe(f.rgb, f.camera_matrix, GravityEstimate.from_up(f.up_cam))
    for _ in range(max(1, args.rounds)):
        for rt, det, pose, pipe, other in built:
            name = label(rt, pose)
            t = times.setdefault(name, {k: [] for k in ("detector_net", "pose_net", *STAGES)})
            for x in net_frames:
                t0 = time.perf_counter()
                det.engine(x)
                t["detector_net"].append(1000 * (time.perf_counter() - t0))
            for _ in range(3):
                t0 = time.perf_counter()
                pose.engine(crops)
                t["pose_net"].append(1000 * (time.perf_counter() - t0))
                if other is not None:
                    t0 = time.perf_counter()
                    other(crops)
                    t.setdefault("other_pose_net", []).append(1000 * (time.perf_counter() - t0))
            for f in frames:
                r = pipe(f.rgb, f.camera_matrix, GravityEstimate.from_up(f.up_cam))
                for s in STAGES:
                    t[s].append(r.timings_ms[s])
                dets.setdefault(name, []).append(len(r))
    print(
        f"\n{'runtime':<20} {'detector net':>16} {f'pose net {args.rois} RoIs':>18} "
        f"{'pipeline total':>16}   pipeline stages p50 (ms)"
    )
    for name, t in times.items():
        d, pn, tot = p50_p90(t["detector_net"]), p50_p90(t["pose_net"]), p50_p90(t["total"])
        stages = ", ".join(f"{s} {np.percentile(t[s], 50):.1f}" for s in STAGES[:-1])
        print(
            f"{name:<20} {d[0]:6.1f} / {d[1]:6.1f}  {pn[0]:7.1f} / {pn[1]:7.1f}  "
            f"{tot[0]:6.1f} / {tot[1]:6.1f}   {stages}; {np.mean(dets[name]):.1f} detections"
        )
    print("(each cell: p50 / p90 ms)")
    for name, t in times.items():
        if "other_pose_net" in t:
            o, pn = p50_p90(t["other_pose_net"]), p50_p90(t["pose_net"])
            w = "w8" if name.endswith("w7") else "w7"
            print(
                f"{name}: other pose graph ({w}) {o[0]:.1f} / {o[1]:.1f} ms at {args.rois} RoIs, "
                f"against {pn[0]:.1f} / {pn[1]:.1f} for its own, taking turns"
            )


if __name__ == "__main__":
    main()
