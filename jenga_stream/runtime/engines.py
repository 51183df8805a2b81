"""Network engines: uint8 frames (B, H, W, 3) in, float32 outputs (B, C, h, w) out, on the
backend and precision of the runtime choice (choice.py).

torch engines wrap the eager fp32 module or the bf16 fast variant each network defines
(detector/infer.py, pose/infer.py); the ONNX Runtime and OpenVINO engines run the graph
exported from the same weights (onnx_export.py): fp32 from the cache (exported there at
first use), int8 as shipped beside the weights (quantize.py), with 7-bit weights for ONNX
Runtime on a CPU without VNNI where the network has such a graph.
"""

from __future__ import annotations

import ctypes
import json
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol

import numpy as np
from torch import nn

from jenga_stream.runtime.choice import Runtime, RuntimeChoiceError
from jenga_stream.runtime.onnx_export import INT8_7BIT, cache_dir, export, graph_name

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


class Engine(Protocol):
    label: str  # e.g. "onnxruntime fp32 (detector-6961488fb6ec.fp32.v1.onnx)"

    def __call__(self, frames: np.ndarray) -> list[np.ndarray]: ...


#: the backends that run the exported ONNX graphs
GRAPH_BACKENDS = ("onnxruntime", "openvino")


class TorchEngine:
    """A torch callable (uint8 frames -> float32 arrays), under inference mode."""

    def __init__(
        self,
        run: Callable[[np.ndarray], list[np.ndarray]],
        label: str,
        module: nn.Module | None = None,
    ) -> None:
        self._run, self.label = run, label
        self.module = module  # what ``run`` calls (for inspection)

    def __call__(self, frames: np.ndarray) -> list[np.ndarray]:
        import torch

        with torch.inference_mode():
            return self._run(frames)


class OrtEngine:
    """An ONNX Runtime InferenceSession on the CPU, ``threads`` intra-op threads that sleep
    when idle (spinning threads cost the other stages and the sinks on 2 cores)."""

    def __init__(self, graph: Path, threads: int) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.log_severity_level = 3  # errors only: no notes on the user's console
        try:
            self.ort = ort.InferenceSession(str(graph), so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # a corrupt or foreign file in the cache
            raise RuntimeChoiceError(f"ONNX Runtime cannot load {graph}: {exc}") from None
        self.input = self.ort.get_inputs()[0].name
        self.graph = graph
        self.label = f"onnxruntime ({graph.name})"

    def __call__(self, frames: np.ndarray) -> list[np.ndarray]:
        out = self.ort.run(None, {self.input: np.ascontiguousarray(frames, np.uint8)})
        return [np.asarray(o, np.float32) for o in out]


class OpenVinoEngine:
    """An OpenVINO compiled model on the CPU plugin: fp32 arithmetic outside the int8
    parts of a quantised graph (the plugin would take bf16 where the CPU has it unless
    told), one stream, ``threads`` threads. Outputs are the request's own buffers, valid
    until the next call."""

    def __init__(self, graph: Path, threads: int) -> None:
        import openvino as ov

        core = ov.Core()
        config = {
            "INFERENCE_NUM_THREADS": threads,
            "NUM_STREAMS": 1,
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_PRECISION_HINT": "f32",
        }
        try:
            with _signal_stack_kept():
                self.compiled = core.compile_model(core.read_model(graph), "CPU", config)
        except Exception as exc:  # a corrupt or foreign file in the cache
            raise RuntimeChoiceError(f"OpenVINO cannot load {graph}: {exc}") from None
        self.request = self.compiled.create_infer_request()
        self.graph = graph
        self.label = f"openvino ({graph.name})"

    def __call__(self, frames: np.ndarray) -> list[np.ndarray]:
        res = self.request.infer({0: np.ascontiguousarray(frames, np.uint8)})
        return [np.asarray(res[o]) for o in self.compiled.outputs]


#: the engine class of each graph backend (``GRAPH_BACKENDS``)
GRAPH_ENGINES: dict[str, type[OrtEngine] | type[OpenVinoEngine]] = {
    "onnxruntime": OrtEngine,
    "openvino": OpenVinoEngine,
}


class _StackT(ctypes.Structure):
    _fields_ = (
        ("ss_sp", ctypes.c_void_p),
        ("ss_flags", ctypes.c_int),
        ("ss_size", ctypes.c_size_t),
    )


@contextmanager
def _signal_stack_kept() -> Iterator[None]:
    """Put the calling thread's alternate signal stack back as it was.

    OpenVINO's CPU plugin points the compiling thread's alternate signal stack at a buffer
    of its own, remembers the stack before, and puts that back when the model goes. With
    two models (detector, then pose) the second remembers the first's buffer; when the
    first goes first, the second puts back a freed buffer. Python runs its signal
    handlers on that stack (SA_ONSTACK), so the next SIGTERM or SIGINT crashes the process
    (a segfault in kill(); tests/runtime/test_engines.py). Linux only."""
    if sys.platform != "linux":
        yield
        return
    libc = ctypes.CDLL(None, use_errno=True)
    before = _StackT()
    libc.sigaltstack(None, ctypes.byref(before))
    try:
        yield
    finally:
        now = _StackT()
        libc.sigaltstack(None, ctypes.byref(now))
        if (now.ss_sp, now.ss_size) != (before.ss_sp, before.ss_size):
            if before.ss_flags & _SS_DISABLE:
                off = _StackT(None, _SS_DISABLE, 0)
                libc.sigaltstack(ctypes.byref(off), None)
            else:
                libc.sigaltstack(ctypes.byref(before), None)


_SS_DISABLE = 2  # <signal.h>


class RuntimeFallback(UserWarning):
    """A network runs on another precision than the runtime's auto pick (no int8 graph)."""


def weight_bits(graph: Path) -> int:
    """7 or 8: the weights of an int8 graph, as its JSON records (``reduce_range``), else
    as its file name says (``INT8_7BIT``)."""
    record = graph.with_suffix(".json")
    try:
        return 7 if json.loads(record.read_text()).get("reduce_range") else 8
    except (OSError, ValueError, AttributeError):
        return 7 if f".{INT8_7BIT}." in graph.name else 8


def int8_graph(weights_id: str, *, seven_bit: bool = False) -> Path | None:
    """The int8 graph of these weights, shipped beside them or made into the cache: one
    with 8-bit weights, or with ``seven_bit`` one with 7-bit weights where the weights have
    it (a network with one graph runs that one)."""
    found = [
        folder / graph_name(weights_id, label)
        for label in ("int8", INT8_7BIT)
        for folder in (WEIGHTS_DIR, cache_dir())
        if (folder / graph_name(weights_id, label)).is_file()
    ]
    want = 7 if seven_bit else 8
    return next((g for g in found if weight_bits(g) == want), found[0] if found else None)


def onnx_graph(
    model: nn.Module,
    weights_id: str,
    precision: str,
    *,
    height: int,
    width: int,
    outputs: Sequence[str] | None = None,
    seven_bit: bool = False,
) -> Path:
    """The ONNX graph of these weights at ``precision``: fp32 from the cache (exported
    there on first use); int8 as shipped beside the weights (calibrated on training
    crops by ``jenga-stream export --int8``; it cannot be made without the data), with
    7-bit weights if ``seven_bit`` and the weights have such a graph (:func:`int8_graph`)."""
    name = graph_name(weights_id, precision)
    if precision == "int8":
        found = int8_graph(weights_id, seven_bit=seven_bit)
        if found is not None:
            return found
        raise RuntimeChoiceError(
            f"no int8 graph for {weights_id} ({name}); make one with "
            "jenga-stream export --int8 --data DIR, or run --precision fp32"
        )
    if precision != "fp32":
        raise RuntimeChoiceError(f"the ONNX graphs are fp32 or int8, not {precision}")
    path = cache_dir() / name
    if not path.is_file():
        try:
            export(
                model,
                path,
                height=height,
                width=width,
                outputs=outputs,
            )
        except OSError as exc:
            raise RuntimeChoiceError(f"cannot write the ONNX cache {path.parent}: {exc}") from None
    return path


def graph_engine(
    model: nn.Module,
    weights_id: str,
    runtime: Runtime,
    *,
    height: int,
    width: int,
    outputs: Sequence[str] | None = None,
) -> OrtEngine | OpenVinoEngine:
    """The ONNX Runtime or OpenVINO engine of these weights (``runtime.backend``)."""
    precision, seven_bit = runtime.precision, runtime.seven_bit_weights
    if (
        precision == "int8"
        and runtime.auto_precision
        and int8_graph(weights_id, seven_bit=seven_bit) is None
    ):
        warnings.warn(
            f"no int8 graph for {weights_id}: it runs fp32 on {runtime.backend} "
            "(jenga-stream export --int8 --data DIR, given these weights, makes one)",
            RuntimeFallback,
            stacklevel=3,
        )
        precision = "fp32"

    def graph() -> Path:
        return onnx_graph(
            model,
            weights_id,
            precision,
            height=height,
            width=width,
            outputs=outputs,
            seven_bit=seven_bit,
        )

    make = GRAPH_ENGINES[runtime.backend]
    path = graph()
    try:
        return make(path, runtime.threads)
    except RuntimeChoiceError:
        if precision != "fp32":  # a shipped int8 graph is not re-made here
            raise
        # a cached export that does not load (truncated by a killed process, a foreign
        # file): exported again, once
        path.unlink(missing_ok=True)
        return make(graph(), runtime.threads)
