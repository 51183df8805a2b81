"""``jenga-stream export``: the fp32 graphs, and int8 graphs calibrated on a train split;
bad requests are one error line; the runtime options are checked before any work."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from jenga_stream.cli import main
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.runtime.choice import choose
from jenga_stream.runtime.engines import OpenVinoEngine, OrtEngine
from jenga_stream.runtime.onnx_export import INT8_7BIT, graph_name


def test_export_writes_fp32_and_calibrated_int8_graphs(
    tiny_detector_data: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "graphs"
    args = ["export", "--int8", "--data", str(tiny_detector_data), "--out", str(out)]
    assert main([*args, "--calibration-images", "6"]) == 0
    pose = PoseEstimator(runtime=choose("torch", "fp32"))
    names = {p.name for p in out.iterdir()}
    for precision in ("fp32", "int8", INT8_7BIT):
        assert graph_name(pose.weights_id, precision) in names
    det_id = next(n for n in names if n.startswith("detector-")).split(".")[0]
    assert graph_name(det_id, "int8") in names and graph_name(det_id, INT8_7BIT) not in names
    for label, seven_bit in (("int8", False), (INT8_7BIT, True)):
        record = json.loads(
            (out / graph_name(pose.weights_id, label)).with_suffix(".json").read_text()
        )
        assert record["weights"] == pose.weights_id and record["calibration"]["used"] == 6
        assert record["calibration"]["inputs"] > 6  # crops: several bricks an image
        assert record["reduce_range"] is seven_bit
        # the graph's int8 weights: within +-64 when 7-bit, up to +-127 when 8-bit
        largest = max(
            int(np.abs(numpy_helper.to_array(w).astype(np.int32)).max())
            for w in onnx.load(str(out / graph_name(pose.weights_id, label))).graph.initializer
            if w.data_type == onnx.TensorProto.INT8
        )
        assert largest <= 64 if seven_bit else largest > 64
    assert "wrote" in capsys.readouterr().out
    crops = np.random.default_rng(0).integers(0, 256, (3, 128, 128, 3), dtype=np.uint8)
    (want,) = pose.engine(crops)
    for engine in (OrtEngine, OpenVinoEngine):
        (fp32,) = engine(out / graph_name(pose.weights_id, "fp32"), 1)(crops)
        np.testing.assert_allclose(fp32, want, atol=1e-3, rtol=1e-4)
        for label in ("int8", INT8_7BIT):
            (int8,) = engine(out / graph_name(pose.weights_id, label), 1)(crops)
            assert int8.shape == want.shape and np.isfinite(int8).all()
            assert np.corrcoef(int8.ravel(), want.ravel())[0, 1] > 0.95


def test_int8_export_needs_training_data(tmp_path: Path, capsys) -> None:
    assert main(["export", "--int8", "--out", str(tmp_path)]) == 2
    assert "--int8 needs --data" in capsys.readouterr().err
    assert main(["export", "--int8", "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "train does not exist" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.onnx"))


def test_an_impossible_runtime_is_one_error_line(tmp_path: Path, capsys) -> None:
    args = ["evaluate-detector", "--data", str(tmp_path), "--split", ".", "--out", "x.json"]
    assert main([*args, "--backend", "torch", "--precision", "int8"]) == 2
    err = capsys.readouterr().err
    assert "torch does not run int8" in err and "Traceback" not in err
    assert main([*args, "--threads", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err


def test_the_evaluate_json_records_the_runtime(small_dataset: Path, tmp_path: Path) -> None:
    want = choose()
    for command, extra in (("evaluate-detector", []), ("evaluate-pose", ["--limit", "6"])):
        out = tmp_path / f"{command}.json"
        args = [command, "--data", str(small_dataset), "--split", "test", "--out", str(out)]
        assert main([*args, *extra]) == 0
        rt = json.loads(out.read_text())["runtime"]
        assert (rt["backend"], rt["precision"]) == (want.backend, want.precision)
        assert rt["cpu"]["model"] == want.cpu.model and not rt["emulated"]


def test_the_int8_weights_option_reaches_the_runtime(capsys) -> None:
    import argparse

    from jenga_stream.cli.runtime import add_runtime_options, runtime_from

    p = argparse.ArgumentParser()
    add_runtime_options(p)
    rt = runtime_from(
        p.parse_args(["--backend", "openvino", "--precision", "int8", "--int8-weights", "7"]),
        ValueError,
    )
    assert rt.seven_bit_weights and rt.to_dict()["int8_weights"] == "7"
    assert "7-bit weights" in capsys.readouterr().err
    pose = PoseEstimator(runtime=rt)
    assert pose.engine.label.endswith(f"({graph_name(pose.weights_id, INT8_7BIT)})")
    # int8 weights without int8: one error naming the option
    args = p.parse_args(["--backend", "torch", "--precision", "fp32", "--int8-weights", "7"])
    with pytest.raises(ValueError, match="--int8-weights 7 needs int8"):
        runtime_from(args, ValueError)
