"""The runtime choice: which backend and precision run the networks, on how many threads.

Made once at start-up (``choose``) and handed to every network; printed, and recorded in
every output that names the weights. ``auto`` never takes an emulated path: bf16 only
where the CPU runs it natively (cpu.py); elsewhere the fastest path measured for that
kind of CPU (``DEFAULTS``, from ``python bench/backends.py``; docs/runtime.md).
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass, field, replace
from typing import Any

from jenga_stream.runtime.cpu import CpuCapability, probe

BACKENDS = ("torch", "onnxruntime", "openvino")
PRECISIONS = ("fp32", "bf16", "int8")
#: which int8 graph runs where a network has two (runtime/quantize.py): ``auto`` takes
#: 7-bit weights for ONNX Runtime on a CPU without VNNI (its u8 x s8 sums saturate there)
#: and 8-bit weights elsewhere; OpenVINO's 8-bit pose graph gives the same outputs on real
#: crops with its kernels capped to AVX2 as with VNNI (docs/runtime.md)
INT8_WEIGHTS = ("auto", "8", "7")

#: the fastest correct (backend, precision) per CPU kind, measured side by side with
#: bench/backends.py (docs/runtime.md); int8 is a default only where it kept the
#: accuracy (issue rule: val mAP and AP50 within 0.005 of fp32) and was faster
DEFAULTS: dict[str, tuple[str, str]] = {
    "amx": ("torch", "bf16"),  # OpenVINO int8 not measured on an AMX CPU yet
    "avx512-bf16": ("openvino", "int8"),  # AMD EPYC Zen 4: 0.71x torch bf16's pipeline time
    "avx512": ("openvino", "fp32"),  # not measured yet: the fp32 path, exact
    "avx2": ("openvino", "int8"),
}
#: the order ``auto`` falls back in when the CPU kind's default backend is not installed
PREFERENCE = ("openvino", "onnxruntime", "torch")
#: what each backend can run
SUPPORTED = {
    "torch": ("fp32", "bf16"),
    "onnxruntime": ("fp32", "int8"),
    "openvino": ("fp32", "int8"),
}


class RuntimeChoiceError(ValueError):
    """A backend / precision / thread request this machine cannot honour."""


@dataclass(frozen=True)
class Runtime:
    backend: str
    precision: str
    threads: int
    cpu: CpuCapability = field(compare=False)
    reason: str = field(default="", compare=False)  # why: auto's rule, or "requested"
    #: the precision is auto's pick: a network without an int8 graph (weights other than
    #: the shipped ones) then runs fp32 on the same backend, with a warning
    auto_precision: bool = field(default=False, compare=False)
    #: which int8 graph a network with two runs (``INT8_WEIGHTS``)
    int8_weights: str = "auto"

    def __post_init__(self) -> None:
        if self.int8_weights not in INT8_WEIGHTS:
            known = ", ".join(INT8_WEIGHTS)
            raise RuntimeChoiceError(
                f"unknown int8 weights {self.int8_weights!r} (choose from {known})"
            )

    @property
    def seven_bit_weights(self) -> bool:
        """Whether a network's 7-bit-weight int8 graph runs, where it has one."""
        if self.int8_weights != "auto":
            return self.int8_weights == "7"
        return self.backend == "onnxruntime" and not self.cpu.vnni

    @property
    def emulated(self) -> bool:
        return self.precision == "bf16" and not self.cpu.native_bf16

    def describe(self) -> str:
        warn = " (bf16 EMULATED on this CPU: slow)" if self.emulated else ""
        if self.precision == "int8" and self.seven_bit_weights:
            warn += " (7-bit weights where a network has them)"
        return (
            f"runtime: {self.backend} {self.precision}, {self.threads} threads{warn} "
            f"[{self.reason}] on {self.cpu.describe()}"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "precision": self.precision,
            "threads": self.threads,
            "reason": self.reason,
            "emulated": self.emulated,
            # int8 only: the weights of the graph each network with two runs
            **(
                {"int8_weights": "7" if self.seven_bit_weights else "8"}
                if self.precision == "int8"
                else {}
            ),
            "cpu": self.cpu.to_dict(),
        }

    def apply_threads(self) -> None:
        """torch's intra-op threads (ONNX Runtime sessions take ``threads`` themselves)."""
        import torch

        torch.set_num_threads(self.threads)


def available(backend: str) -> bool:
    if backend == "torch":
        return True
    return importlib.util.find_spec(backend) is not None


def choose(
    backend: str = "auto",
    precision: str = "auto",
    threads: int | None = None,
    cpu: CpuCapability | None = None,
    int8_weights: str = "auto",
) -> Runtime:
    """The runtime for this process. ``cpu``: the capability to choose for (default: this
    machine's, ``probe()``). What ``auto`` leaves open is filled from ``DEFAULTS`` for the
    CPU's kind; a request that cannot run here is a RuntimeChoiceError saying why.
    ``int8_weights``: which int8 graph a network with two runs (``INT8_WEIGHTS``)."""
    if int8_weights not in INT8_WEIGHTS:
        known = ", ".join(INT8_WEIGHTS)
        raise RuntimeChoiceError(f"unknown int8 weights {int8_weights!r} (choose from {known})")
    rt = _choose(backend, precision, threads, probe() if cpu is None else cpu)
    if int8_weights != "auto" and rt.precision != "int8":
        raise RuntimeChoiceError(
            f"--int8-weights {int8_weights} needs int8; this runtime is {rt.backend} "
            f"{rt.precision} (add --precision int8)"
        )
    return replace(rt, int8_weights=int8_weights)


def _choose(backend: str, precision: str, threads: int | None, cpu: CpuCapability) -> Runtime:
    if backend != "auto" and backend not in BACKENDS:
        known = ", ".join(BACKENDS)
        raise RuntimeChoiceError(f"unknown backend {backend!r} (choose from auto, {known})")
    if precision != "auto" and precision not in PRECISIONS:
        known = ", ".join(PRECISIONS)
        raise RuntimeChoiceError(f"unknown precision {precision!r} (choose from auto, {known})")
    if threads is not None and threads < 1:
        raise RuntimeChoiceError(f"--threads must be at least 1, got {threads}")
    n = threads or default_threads(cpu)
    if backend != "auto" and not available(backend):
        raise RuntimeChoiceError(f"backend {backend} is not installed (pip install {backend})")
    best_backend, best_precision = DEFAULTS.get(cpu.kind, ("torch", "fp32"))
    if best_precision == "bf16" and not cpu.native_bf16:  # never an emulated default
        best_precision = "fp32"
    if backend != "auto" and precision != "auto":
        if precision not in SUPPORTED[backend]:
            can = ", ".join(SUPPORTED[backend])
            raise RuntimeChoiceError(f"{backend} does not run {precision} (it runs {can})")
        return Runtime(backend, precision, n, cpu, "requested")
    if backend == "auto" and precision == "auto":
        if available(best_backend):
            why = f"auto: measured for {cpu.kind}"
            return Runtime(best_backend, best_precision, n, cpu, why, auto_precision=True)
        b = next(b for b in PREFERENCE if available(b))
        p = _torch_precision(cpu) if b == "torch" else "fp32"
        why = f"auto: {best_backend} not installed"
        return Runtime(b, p, n, cpu, why, auto_precision=True)
    if backend == "auto":  # a precision asked for: the best installed backend that runs it
        order = (best_backend, *PREFERENCE)
        runs = [b for b in order if precision in SUPPORTED[b] and available(b)]
        if not runs:
            raise RuntimeChoiceError(f"no installed backend runs {precision}")
        return Runtime(runs[0], precision, n, cpu, f"requested {precision}; auto backend")
    # a backend asked for: the CPU kind's precision if that backend runs it, never bf16
    # where it would be emulated
    p = best_precision if best_precision in SUPPORTED[backend] else "fp32"
    if backend == "torch":
        p = _torch_precision(cpu)
    why = f"requested {backend}; auto precision"
    return Runtime(backend, p, n, cpu, why, auto_precision=True)


def from_spec(spec: str, threads: int | None = None) -> Runtime:
    """``"backend:precision"`` (either may be ``auto``; ``"auto"`` alone: both)."""
    backend, _, precision = spec.partition(":")
    return choose(backend or "auto", precision or "auto", threads)


def _torch_precision(cpu: CpuCapability) -> str:
    return "bf16" if cpu.native_bf16 else "fp32"


def default_threads(cpu: CpuCapability) -> int:
    """torch's own default (the cores, or OMP_NUM_THREADS when set)."""
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.isdigit() and int(env) > 0 else max(1, cpu.cores)
