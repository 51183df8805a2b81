"""How near each shipped int8 graph of the pose network comes to fp32, on real crops.

    python bench/int8_fidelity.py --data data/bricks_s2/test [--images 30]
        [--backends openvino,onnxruntime]

Crops (128 px) around the GT boxes of the bricks at least 10% visible in the first
``--images`` images of a split, as the pose stage is trained on them; torch fp32 gives the
reference. Per backend and pose graph (``int8``: 8-bit weights; ``int8w7``: 7-bit,
runtime/quantize.py): the RMS of the bit logits off fp32 on the cells fp32 calls
visible, the share of those bits whose sign flips, and the share of mask cells that flip.
Run under ``ONEDNN_MAX_CPU_ISA=AVX2`` on a VNNI machine, OpenVINO's int8 kernels run as on
a CPU without VNNI (docs/runtime.md); ONNX Runtime's do not follow the cap.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.detector.data import load_rgb
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import by_image, crop, read_instances
from jenga_stream.runtime.choice import available, choose
from jenga_stream.runtime.cpu import probe
from jenga_stream.runtime.engines import GRAPH_ENGINES, WEIGHTS_DIR
from jenga_stream.runtime.onnx_export import INT8_7BIT, graph_name


def crops_of(split: Path, images: int, size: int) -> list[np.ndarray]:
    """Batches of 32 crops around the visible boxes of the first ``images`` images."""
    groups = list(by_image(read_instances(split, min_visib=0.1)).values())[:images]
    if not groups:
        raise SystemExit(f"{split} has no bricks at least 10% visible (jenga-stream generate)")
    crops = []
    for insts in groups:
        rgb = load_rgb(insts[0].rgb_path)
        crops += [crop(rgb, RoI.around(i.box), size) for i in insts]
    return [np.stack(crops[i : i + 32]) for i in range(0, len(crops), 32)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a BOP split directory")
    p.add_argument("--images", type=int, default=30)
    p.add_argument("--backends", default="openvino,onnxruntime")
    args = p.parse_args()
    print(f"# CPU {probe().describe()}")
    pose = PoseEstimator(runtime=choose("torch", "fp32"))
    m = pose.config.model
    batches = crops_of(args.data, args.images, m.input_size)
    ref = np.concatenate([pose.engine(b)[0] for b in batches])
    bits = slice(1, 1 + m.bits)
    visible = np.broadcast_to(ref[:, :1] > 0, ref[:, bits].shape)
    print(f"# {len(ref)} crops of {args.data}; reference torch fp32 ({pose.weights_id})")
    print(
        f"{'backend':<12} {'graph':<8} {'bit-logit RMS':>14} {'bit flips':>10} {'mask flips':>11}"
    )
    for backend in args.backends.split(","):
        if backend not in ("openvino", "onnxruntime"):
            raise SystemExit(
                f"--backends: {backend!r} is not a graph backend (openvino, onnxruntime)"
            )
        if not available(backend):
            print(f"# {backend}: not installed")
            continue
        make = GRAPH_ENGINES[backend]
        for label in ("int8", INT8_7BIT):
            path = WEIGHTS_DIR / graph_name(pose.weights_id, label)
            if not path.is_file():
                continue
            engine = make(path, choose(backend, "int8").threads)
            got = np.concatenate([engine(b)[0].copy() for b in batches])
            diff = (got - ref)[:, bits][visible]
            flips = ((got[:, bits] > 0) != (ref[:, bits] > 0))[visible].mean()
            mask = ((got[:, 0] > 0) != (ref[:, 0] > 0)).mean()
            rms = float(np.sqrt((diff**2).mean()))
            print(f"{backend:<12} {label:<8} {rms:>14.4f} {flips:>10.5f} {mask:>11.5f}")


if __name__ == "__main__":
    main()
