"""The runtime choice: auto never takes an emulated path, honours oneDNN's ISA cap, and a
request this machine cannot run is refused with the reason."""

from __future__ import annotations

import dataclasses

import pytest

from jenga_stream.runtime import choice, cpu
from jenga_stream.runtime.choice import RuntimeChoiceError, choose
from jenga_stream.runtime.cpu import CpuCapability

AVX2 = CpuCapability("AMD EPYC", ("avx2", "fma"), 2, "AVX2", None, False)
AMX = CpuCapability(
    "Intel Xeon",
    ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_int8"),
    2,
    "AVX512",
    None,
    True,
)
# AVX-512 but no bf16 instructions: oneDNN would emulate bf16 there too
SKYLAKE = CpuCapability("Intel Xeon", ("avx2", "fma", "avx512f"), 2, "AVX512", None, False)
# AMD EPYC Zen 4: native bf16 and VNNI, no AMX
ZEN4 = CpuCapability(
    "AMD EPYC", ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16"), 2, "AVX512", None, True
)


def test_auto_takes_bf16_only_where_it_is_native() -> None:
    assert choose(cpu=AMX).precision == "bf16"
    for machine in (AVX2, SKYLAKE):
        rt = choose(cpu=machine)
        assert rt.precision != "bf16" and not rt.emulated
        # asking for torch alone still gets no emulated bf16
        torch_rt = choose("torch", cpu=machine)
        assert torch_rt.precision == "fp32"


def test_auto_never_picks_emulated_bf16_whatever_the_defaults_say(monkeypatch) -> None:
    # a defaults table that wrongly names bf16 for a CPU kind must not make auto emulate
    monkeypatch.setitem(choice.DEFAULTS, "avx2", ("torch", "bf16"))
    rt = choose(cpu=AVX2)
    assert (rt.backend, rt.precision) == ("torch", "fp32") and not rt.emulated
    assert choose("torch", cpu=AVX2).precision == "fp32"


def test_the_capability_query_honours_onednn_max_cpu_isa(monkeypatch) -> None:
    monkeypatch.setattr(cpu, "torch_bf16_hardware", lambda: True)  # an AMX machine
    cpu.probe.cache_clear()
    try:
        monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
        monkeypatch.delenv("DNNL_MAX_CPU_ISA", raising=False)
        assert cpu.probe().native_bf16
        cpu.probe.cache_clear()
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
        capped = cpu.probe()
        assert not capped.native_bf16 and capped.onednn_max_isa == "AVX2"
        assert choose(cpu=capped).precision != "bf16"
        cpu.probe.cache_clear()
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "avx512_core_amx")  # case as users type it
        assert cpu.probe().native_bf16
    finally:
        cpu.probe.cache_clear()


def test_no_bf16_hardware_means_no_native_bf16(monkeypatch) -> None:
    monkeypatch.setattr(cpu, "torch_bf16_hardware", lambda: False)
    cpu.probe.cache_clear()
    try:
        assert not cpu.probe().native_bf16
    finally:
        cpu.probe.cache_clear()


def test_a_missing_backend_falls_back_to_an_installed_one(monkeypatch) -> None:
    monkeypatch.setattr(choice, "available", lambda b: b == "torch")
    rt = choose(cpu=AVX2)
    assert (rt.backend, rt.precision) == ("torch", "fp32") and "not installed" in rt.reason
    with pytest.raises(RuntimeChoiceError, match="openvino is not installed"):
        choose("openvino", cpu=AVX2)


def test_requests_that_cannot_run_are_refused_with_the_reason() -> None:
    with pytest.raises(RuntimeChoiceError, match="torch does not run int8"):
        choose("torch", "int8", cpu=AVX2)
    with pytest.raises(RuntimeChoiceError, match="onnxruntime does not run bf16"):
        choose("onnxruntime", "bf16", cpu=AVX2)
    with pytest.raises(RuntimeChoiceError, match="unknown backend 'tensorrt'"):
        choose("tensorrt", cpu=AVX2)
    with pytest.raises(RuntimeChoiceError, match="at least 1"):
        choose(threads=0, cpu=AVX2)


def test_an_explicit_emulated_request_runs_but_says_so() -> None:
    rt = choose("torch", "bf16", cpu=AVX2)
    assert rt.emulated and "EMULATED" in rt.describe()
    assert rt.to_dict()["emulated"] is True
    assert not choose("torch", "bf16", cpu=AMX).emulated


def test_the_record_names_the_cpu_and_the_choice() -> None:
    rt = choose(cpu=AVX2, threads=1)
    d = rt.to_dict()
    assert d["threads"] == 1 and d["cpu"]["model"] == "AMD EPYC"
    assert d["cpu"]["flags"] == ["avx2", "fma"] or tuple(d["cpu"]["flags"]) == ("avx2", "fma")
    assert d["cpu"]["kind"] == "avx2" and d["backend"] == rt.backend
    assert "AMD EPYC" in rt.describe() and rt.backend in rt.describe()


def test_cpu_kinds() -> None:
    assert AVX2.kind == "avx2" and AMX.kind == "amx" and SKYLAKE.kind == "avx512"
    capped = dataclasses.replace(SKYLAKE, onednn_max_isa="AVX2")
    assert capped.kind == "avx2"
    assert cpu.onednn_cap_allows(None, "AVX512_CORE_AMX")
    assert not cpu.onednn_cap_allows("AVX2", "AVX512_CORE")
    assert cpu.onednn_cap_allows("not-an-isa", "AVX512_CORE")  # oneDNN ignores it too


def test_vnni_is_read_from_the_flags_and_honours_the_onednn_cap() -> None:
    alder = CpuCapability("Intel Core", ("avx2", "fma", "avx_vnni"), 2, "AVX2", None, False)
    assert ZEN4.vnni and alder.vnni and AMX.vnni
    assert not AVX2.vnni and not SKYLAKE.vnni  # AVX-512 without VNNI saturates too
    # capped below the ISA that first uses each VNNI flag: treated as a CPU without it
    assert not dataclasses.replace(ZEN4, onednn_max_isa="AVX512_CORE").vnni
    assert dataclasses.replace(ZEN4, onednn_max_isa="AVX512_CORE_VNNI").vnni
    assert not dataclasses.replace(alder, onednn_max_isa="AVX2").vnni
    assert not dataclasses.replace(AMX, onednn_max_isa="AVX2").vnni
    assert "int8 VNNI" in ZEN4.describe() and "int8 without VNNI" in AVX2.describe()
    assert choose(cpu=ZEN4).to_dict()["cpu"]["vnni"] is True


def test_the_int8_weights_choice() -> None:
    # auto: 7-bit weights only for ONNX Runtime on a CPU without VNNI
    assert choose("onnxruntime", "int8", cpu=AVX2).seven_bit_weights
    assert not choose("onnxruntime", "int8", cpu=ZEN4).seven_bit_weights
    assert not choose("openvino", "int8", cpu=AVX2).seven_bit_weights
    assert not choose(cpu=AVX2).seven_bit_weights  # auto there: OpenVINO int8
    # asked for: either way on any backend, recorded and named at start-up
    rt = choose("openvino", "int8", cpu=ZEN4, int8_weights="7")
    assert rt.seven_bit_weights and rt.to_dict()["int8_weights"] == "7"
    assert "7-bit weights" in rt.describe()
    assert not choose("onnxruntime", "int8", cpu=AVX2, int8_weights="8").seven_bit_weights
    assert "7-bit" not in choose("openvino", "int8", cpu=ZEN4).describe()
    with pytest.raises(RuntimeChoiceError, match="unknown int8 weights '6'"):
        choose(cpu=AVX2, int8_weights="6")
    with pytest.raises(RuntimeChoiceError, match="unknown int8 weights"):
        dataclasses.replace(rt, int8_weights="6")
    with pytest.raises(RuntimeChoiceError, match="needs int8; this runtime is torch bf16"):
        choose(cpu=AMX, int8_weights="7")  # auto on AMX: torch bf16
    assert "int8_weights" not in choose("torch", "fp32", cpu=ZEN4).to_dict()
