"""What this CPU can run natively, as torch / oneDNN and the kernel report it.

bf16 counts as native only where the CPU has bf16 instructions (AVX512-BF16 or AMX-BF16)
*and* oneDNN is allowed to use them: ``ONEDNN_MAX_CPU_ISA`` (oneDNN's documented cap, also
spelled ``DNNL_MAX_CPU_ISA``) set below ``AVX512_CORE_BF16`` makes oneDNN emulate bf16 on
such a machine as on an AVX2-only one, so it counts as not native.

VNNI (AVX-VNNI, AVX512-VNNI, AMX-INT8) sums int8 products in 32 bits. Without it the
u8 x s8 kernels pair products in 16-bit sums that can saturate, so ONNX Runtime runs the
7-bit-weight int8 graphs there (runtime/quantize.py). The same oneDNN cap counts: capped
below a VNNI ISA, the CPU is treated as one without it. OpenVINO's int8 kernels follow
the cap too; ONNX Runtime's do not, so under such a cap it runs the 7-bit graph it would
not need (safe: 7-bit weights run correctly anywhere).
"""

from __future__ import annotations

import os
import platform
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path
from typing import Any

#: the flags worth reporting, as /proc/cpuinfo spells them
FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8")

#: oneDNN's ISA names in increasing order (its CPU dispatcher documentation); a cap at a
#: name allows that ISA and every one before it
ONEDNN_ISAS = (
    "SSE41",
    "AVX",
    "AVX2",
    "AVX2_VNNI",
    "AVX2_VNNI_2",
    "AVX512_CORE",
    "AVX512_CORE_VNNI",
    "AVX512_CORE_BF16",
    "AVX10_1_512",
    "AVX512_CORE_FP16",
    "AVX10_1_512_AMX",
    "AVX512_CORE_AMX",
    "AVX10_1_512_AMX_FP16",
    "AVX512_CORE_AMX_FP16",
    "AVX10_2_512",
    "AVX10_2_512_AMX_2",
    "DEFAULT",
    "ALL",
)
BF16_ISA = ONEDNN_ISAS.index("AVX512_CORE_BF16")
#: each VNNI flag and the oneDNN ISA that first uses it
VNNI_ISAS = {
    "avx_vnni": "AVX2_VNNI",
    "avx512_vnni": "AVX512_CORE_VNNI",
    "amx_int8": "AVX512_CORE_AMX",
}
#: torch.cpu's queries of the hardware (cpuinfo); either one means native bf16
BF16_QUERIES = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")


@dataclass(frozen=True)
class CpuCapability:
    model: str
    flags: tuple[str, ...]  # the subset of FLAGS this CPU has
    cores: int
    torch_capability: str  # ATen's kernel level: DEFAULT, AVX2, AVX512, ...
    onednn_max_isa: str | None  # the user's cap on oneDNN, if set
    native_bf16: bool

    def has(self, flag: str) -> bool:
        return flag in self.flags

    @property
    def kind(self) -> str:
        """The CPU class the runtime defaults are measured for."""
        if self.native_bf16:
            return "amx" if self.has("amx_bf16") else "avx512-bf16"
        return "avx512" if self.has("avx512f") and self._isa_allows("AVX512_CORE") else "avx2"

    @property
    def vnni(self) -> bool:
        """int8 dot products in 32-bit sums, as the oneDNN cap allows."""
        return any(self.has(f) and self._isa_allows(isa) for f, isa in VNNI_ISAS.items())

    def _isa_allows(self, isa: str) -> bool:
        return onednn_cap_allows(self.onednn_max_isa, isa)

    def describe(self) -> str:
        cap = f", ONEDNN_MAX_CPU_ISA={self.onednn_max_isa}" if self.onednn_max_isa else ""
        flags = " ".join(self.flags) or "none of " + " ".join(FLAGS)
        bf16 = "native" if self.native_bf16 else "emulated"
        vnni = "int8 VNNI" if self.vnni else "int8 without VNNI"
        return f"{self.model} ({self.cores} cores; {flags}; bf16 {bf16}; {vnni}{cap})"

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "kind": self.kind, "vnni": self.vnni}


def onednn_cap_allows(cap: str | None, isa: str) -> bool:
    """Whether oneDNN, capped at ``cap`` (None: no cap), may use ``isa``. An unknown cap
    name is ignored by oneDNN, and so here."""
    if cap is None or cap.upper() not in ONEDNN_ISAS:
        return True
    return ONEDNN_ISAS.index(cap.upper()) >= ONEDNN_ISAS.index(isa)


def _cpuinfo(path: Path = Path("/proc/cpuinfo")) -> tuple[str, set[str]]:
    model, flags = platform.processor() or platform.machine(), set[str]()
    try:
        text = path.read_text()
    except OSError:
        return model, flags
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and value.strip():
            model = value.strip()
        elif key == "flags":
            flags = set(value.split())
            break  # every core reports the same; the model name comes first
    return model, flags


def torch_bf16_hardware() -> bool:
    """torch's own answer: does this CPU have native bf16 (AVX512-BF16 or AMX tiles)?"""
    import torch.cpu

    queries = [getattr(torch.cpu, n, None) for n in BF16_QUERIES]
    if any(q is not None for q in queries):
        return any(q() for q in queries if q is not None)
    return bool({"amx_bf16", "avx512_bf16"} & _cpuinfo()[1])  # a torch without the queries


@cache
def probe() -> CpuCapability:
    """This machine's capability (read once per process)."""
    import torch

    model, flags = _cpuinfo()
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or None
    native = torch_bf16_hardware() and onednn_cap_allows(cap, ONEDNN_ISAS[BF16_ISA])
    return CpuCapability(
        model=model,
        flags=tuple(f for f in FLAGS if f in flags),
        cores=os.cpu_count() or 1,
        torch_capability=str(torch.backends.cpu.get_cpu_capability()),
        onednn_max_isa=cap,
        native_bf16=native,
    )


def train_bf16(requested: bool) -> bool:
    """bf16 autocast for training and validation where a config asks for it (the
    ``train.bf16`` of the network configs) and this CPU runs it natively; elsewhere
    fp32, which emulated bf16 would make several times slower."""
    return requested and probe().native_bf16


def train_machine(requested_bf16: bool) -> dict[str, str]:
    """What a training run records of where it ran: its precision and the CPU."""
    return {
        "train_precision": "bf16" if train_bf16(requested_bf16) else "fp32",
        "train_cpu": probe().describe(),
    }
