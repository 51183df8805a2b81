"""The graph backends compute what torch fp32 computes: on real frames and crops, and for
the whole pipeline over a recorded sequence (the same picks)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from jenga_stream.detector.data import load_rgb, resize_for_network
from jenga_stream.detector.infer import Detector
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import by_image, crop, read_instances
from jenga_stream.runtime.choice import RuntimeChoiceError, available, choose
from jenga_stream.runtime.cpu import probe
from jenga_stream.runtime.engines import WEIGHTS_DIR, OpenVinoEngine, int8_graph, weight_bits
from jenga_stream.runtime.onnx_export import INT8_7BIT, graph_name

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "sample.mcap"
GRAPH_BACKENDS = [b for b in ("onnxruntime", "openvino") if available(b)]
TORCH = choose("torch", "fp32")


@pytest.fixture(scope="module")
def real_inputs(small_dataset: Path) -> tuple[np.ndarray, np.ndarray]:
    """A detector frame and 24 RoI crops around the GT bricks of the fixture split."""
    images = by_image(read_instances(small_dataset / "test", min_visib=0.1))
    insts = max(images.values(), key=len)
    rgb = load_rgb(insts[0].rgb_path)
    det = Detector(runtime=TORCH)
    frame, _, _ = resize_for_network(rgb, det.config.input_size, det.config.infer.resize)
    crops = np.stack([crop(rgb, RoI.around(i.box), 128) for i in insts[:24]])
    return frame[None], crops


@pytest.mark.parametrize("backend", GRAPH_BACKENDS)
def test_graph_backends_equal_torch_fp32_on_real_inputs(real_inputs, backend) -> None:
    frame, crops = real_inputs
    rt = choose(backend, "fp32")
    for torch_net, graph_net, x in (
        (Detector(runtime=TORCH), Detector(runtime=rt), frame),
        (PoseEstimator(runtime=TORCH), PoseEstimator(runtime=rt), crops),
    ):
        want, got = torch_net.engine(x), graph_net.engine(x)
        assert len(want) == len(got)
        for a, b in zip(want, got, strict=True):
            assert a.shape == b.shape
            # fp32 with BN and 1/255 folded: rounding only (measured 2e-5 on logits)
            np.testing.assert_allclose(b, a, atol=1e-3, rtol=1e-4)


@pytest.mark.parametrize("backend", GRAPH_BACKENDS)
@pytest.mark.parametrize("vnni", [True, False])
def test_int8_graphs_keep_the_masks_and_the_first_bits(real_inputs, backend, vnni) -> None:
    _, crops = real_inputs
    pose = PoseEstimator(runtime=TORCH)
    for label in ("int8", INT8_7BIT):  # shipped: 8-bit weights, and 7-bit for ORT
        assert (WEIGHTS_DIR / graph_name(pose.weights_id, label)).is_file()
    rt = choose(backend, "int8")
    flags = ("avx2", "fma", *(("avx512_vnni",) * vnni))
    cpu = dataclasses.replace(rt.cpu, flags=flags, onednn_max_isa=None)
    q = PoseEstimator(runtime=dataclasses.replace(rt, cpu=cpu))
    # 7-bit weights only for ONNX Runtime without VNNI, where its u8 x s8 sums saturate
    seven_bit = backend == "onnxruntime" and not vnni
    want = graph_name(pose.weights_id, INT8_7BIT if seven_bit else "int8")
    assert q.engine.label.endswith(f"({want})")
    asked = dataclasses.replace(rt, cpu=cpu, int8_weights="8" if seven_bit else "7")
    other = graph_name(pose.weights_id, "int8" if seven_bit else INT8_7BIT)
    assert PoseEstimator(runtime=asked).engine.label.endswith(f"({other})")
    if backend == "onnxruntime" and vnni and not probe().vnni:
        return  # 8-bit weights on ONNX Runtime's saturating kernels: the case it avoids
    (a,), (b,) = pose.engine(crops), q.engine(crops)
    assert ((a[:, 0] > 0) == (b[:, 0] > 0)).mean() > 0.98  # the visible mask
    assert ((a[:, 1:4] > 0) == (b[:, 1:4] > 0)).mean() > 0.95  # the first three bits


def test_the_int8_graph_with_8_or_7_bit_weights() -> None:
    pose, det = PoseEstimator(runtime=TORCH), Detector(runtime=TORCH)
    eight = int8_graph(pose.weights_id)
    seven = int8_graph(pose.weights_id, seven_bit=True)
    assert eight is not None and eight.name == graph_name(pose.weights_id, "int8")
    assert seven is not None and seven.name == graph_name(pose.weights_id, INT8_7BIT)
    # the detector has one graph (8-bit weights, measured on both kinds of CPU)
    for seven_bit in (True, False):
        found = int8_graph(det.weights_id, seven_bit=seven_bit)
        assert found is not None and found.name == graph_name(det.weights_id, "int8")
    assert int8_graph("pose-000000000000") is None


def test_a_graph_s_json_says_its_weights(onnx_cache: Path) -> None:
    # a graph named int8 whose record says 7-bit weights (an older export) counts as 7-bit
    graph = onnx_cache / graph_name("pose-000000000001", "int8")
    graph.write_bytes(b"graph")
    graph.with_suffix(".json").write_text('{"reduce_range": true}')
    assert weight_bits(graph) == 7
    assert int8_graph("pose-000000000001", seven_bit=True) == graph
    assert int8_graph("pose-000000000001") == graph  # its only graph
    eight = onnx_cache / graph_name("pose-000000000001", INT8_7BIT)
    eight.write_bytes(b"graph")
    eight.with_suffix(".json").write_text('{"reduce_range": false}')
    assert int8_graph("pose-000000000001") == eight
    assert int8_graph("pose-000000000001", seven_bit=True) == graph
    assert weight_bits(onnx_cache / "pose-x.int8w7.v2.onnx") == 7  # no record: the name


@pytest.mark.skipif(not available("openvino"), reason="OpenVINO not installed")
def test_8_bit_pose_weights_are_nearer_fp32_than_7_bit(real_inputs) -> None:
    _, crops = real_inputs
    pose = PoseEstimator(runtime=TORCH)
    (want,) = pose.engine(crops)
    visible = np.broadcast_to((want[:, :1] > 0), want[:, 1:18].shape)

    def rmse(label: str) -> float:
        (got,) = OpenVinoEngine(WEIGHTS_DIR / graph_name(pose.weights_id, label), 1)(crops)
        return float(np.sqrt(((got - want)[:, 1:18][visible] ** 2).mean()))

    # bit logits on the visible cells; 607 crops of data/bricks_s2: 0.083 against 0.117,
    # the same with OpenVINO's kernels capped to AVX2 (ONEDNN_MAX_CPU_ISA=AVX2)
    assert rmse("int8") < 0.9 * rmse(INT8_7BIT)


def test_the_graph_is_exported_once_per_weights(onnx_cache: Path) -> None:
    rt = choose(GRAPH_BACKENDS[0], "fp32")
    det = Detector(runtime=rt)
    path = onnx_cache / graph_name(det.weights_id, "fp32")
    assert path.is_file() and det.weights_id.startswith("detector-")
    before = path.stat().st_mtime_ns
    Detector(runtime=rt)
    assert path.stat().st_mtime_ns == before  # read from the cache, not exported again


def test_a_missing_int8_graph_is_a_clear_error(tmp_path: Path) -> None:
    from jenga_stream.runtime.engines import onnx_graph

    with pytest.raises(RuntimeChoiceError, match="no int8 graph for pose-000000000000"):
        onnx_graph(
            PoseEstimator(runtime=TORCH).model, "pose-000000000000", "int8", height=128, width=128
        )


def test_a_corrupt_cached_graph_is_exported_again(onnx_cache: Path) -> None:
    rt = choose(GRAPH_BACKENDS[0], "fp32")
    pose = PoseEstimator(runtime=rt)
    path = onnx_cache / graph_name(pose.weights_id, "fp32")
    path.write_bytes(b"truncated")
    again = PoseEstimator(runtime=rt)
    assert "truncated" not in path.read_bytes()[:20].decode(errors="ignore")
    assert path.stat().st_size > 1_000_000
    x = np.zeros((2, 128, 128, 3), np.uint8)
    np.testing.assert_allclose(again.engine(x)[0], pose.engine(x)[0], atol=1e-4)


@pytest.mark.parametrize("backend", GRAPH_BACKENDS)
def test_the_pipeline_gives_the_same_picks_on_a_recording(backend) -> None:
    from jenga_stream.pipeline import Pipeline
    from jenga_stream.streaming.mcap import McapSource
    from jenga_stream.streaming.runner import Runner

    def results(rt) -> list:
        pipe = Pipeline(Detector(runtime=rt), PoseEstimator(runtime=rt))
        runner = Runner(McapSource(RECORDING), pipe, [], progress=False, track=False)
        out = []
        for i, frame in enumerate(runner.source):
            if i >= 8:
                break
            result = runner.step(frame)
            assert result is not None
            out.append(result)
        return out

    want, got = results(TORCH), results(choose(backend, "fp32"))
    assert sum(len(r.picks) for r in want) >= 8  # the recording has picks to compare
    same_frames = 0
    for a, b in zip(want, got, strict=True):
        assert len(a.poses) == len(b.poses)  # the same detections
        ta = [p.cam_from_obj[:3, 3] for p in a.picks]
        tb = [p.cam_from_obj[:3, 3] for p in b.picks]
        same = len(ta) == len(tb) and all(
            np.linalg.norm(x - y) < 2e-3 for x, y in zip(ta, tb, strict=True)
        )
        same_frames += same
        if not same:
            # a near tie: one code bit whose logit sits at 0 flips between runtimes and
            # moves a pose by 11 mm, its visibility 0.996 -> 0.987 against the other
            # pick's 0.992 (AMD EPYC Zen 4, frame 0, no gravity yet); the other's pick
            # survived every filter under torch too
            assert len(b.selection.picks) and len(a.selection.picks)
            assert a.selection.reasons[int(b.selection.picks[0])] == "not_top_k"
    # same bricks, same order, same place, in all frames but one at most
    assert same_frames >= len(want) - 1


@pytest.mark.skipif(not available("openvino"), reason="OpenVINO not installed")
def test_signals_still_arrive_after_openvino_models_come_and_go(tmp_path: Path) -> None:
    """OpenVINO points the thread's alternate signal stack at a buffer it frees with the
    model: without the engine's guard the next SIGTERM crashes the process (in a child
    here, so that a crash fails this test, not the suite)."""
    import subprocess
    import sys

    script = """
import gc, os, signal, time
import numpy as np
from jenga_stream.detector.infer import Detector
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.runtime.choice import choose
rt = choose("openvino", "fp32")
det = Detector(runtime=rt)
pose = PoseEstimator(runtime=rt)
pose.engine(np.zeros((2, 128, 128, 3), np.uint8))
del det  # the first model goes first: the second then puts back the freed stack
gc.collect()
del pose
gc.collect()
got = []
signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
for _ in range(3):
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(0.01)
print("delivered", len(got))
"""
    env = {**os.environ, "JENGA_STREAM_CACHE": os.environ["JENGA_STREAM_CACHE"]}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "delivered 3" in done.stdout


def test_other_weights_without_an_int8_graph_run_fp32_under_auto(tmp_path: Path) -> None:
    import dataclasses

    import torch

    from jenga_stream.pose.infer import WEIGHTS
    from jenga_stream.runtime.cpu import CpuCapability
    from jenga_stream.runtime.engines import RuntimeFallback

    blob = torch.load(WEIGHTS, map_location="cpu", weights_only=True)
    blob["meta"] = {**blob["meta"], "note": "retrained"}  # other bytes: another weights id
    other = tmp_path / "mine.pt"
    torch.save(blob, other)
    avx2 = CpuCapability("AMD EPYC", ("avx2", "fma"), 2, "AVX2", None, False)
    rt = choose(cpu=avx2)
    assert rt.precision == "int8" and rt.auto_precision
    with pytest.warns(RuntimeFallback, match="no int8 graph for mine-"):
        est = PoseEstimator(other, runtime=rt)
    assert ".fp32." in est.engine.label
    with pytest.raises(RuntimeChoiceError, match="no int8 graph"):  # asked for: refused
        PoseEstimator(other, runtime=dataclasses.replace(rt, auto_precision=False))
