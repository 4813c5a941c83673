"""Precision that fits the hardware: what the CPU and GPU offer (ctoprl.hardware)."""

from __future__ import annotations

import pytest
import torch

from ctoprl.hardware import (
    FLAGS_ENV,
    bf16_native,
    cpu_info,
    cuda_bf16_native,
    describe,
    parse_cpuinfo,
)

# The first processor of /proc/cpuinfo texts, trimmed to what is read.
XEON_AMX = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu sse2 avx fma avx2 avx512f avx512dq avx512bw avx512vl avx512_bf16 amx_bf16 amx_tile
processor\t: 1
model name\t: another model
flags\t\t: fpu
"""
ZEN4 = """processor\t: 0
model name\t: AMD EPYC 9654 96-Core Processor
flags\t\t: fpu sse2 avx fma avx2 avx512f avx512bw avx512vl avx512_bf16 avx512_vnni
"""
EPYC_AVX2 = """processor\t: 0
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx f16c fma avx2 bmi2 sha_ni vaes vpclmulqdq
"""
SKYLAKE = """processor\t: 0
model name\t: Intel(R) Xeon(R) Gold 6148 CPU @ 2.40GHz
flags\t\t: fpu sse2 avx fma avx2 avx512f avx512dq avx512bw avx512vl
"""
AVX2_ONLY = "avx2 fma"  # CTOPRL_CPU_FLAGS: a CPU without native bf16, whatever this one is

@pytest.fixture(autouse=True)
def own_flags(monkeypatch):
    """The CPU's own flags, whatever the environment says."""
    monkeypatch.delenv(FLAGS_ENV, raising=False)


# --------------------------------------------------------------------------- detection
@pytest.mark.parametrize("text, model, flags, native", [
    (XEON_AMX, "Intel(R) Xeon(R) Platinum 8480+",
     ("amx_bf16", "avx512_bf16", "avx512f", "avx2", "fma"), True),
    (ZEN4, "AMD EPYC 9654 96-Core Processor", ("avx512_bf16", "avx512f", "avx2", "fma"), True),
    (EPYC_AVX2, "AMD EPYC", ("avx2", "fma"), False),
    (SKYLAKE, "Intel(R) Xeon(R) Gold 6148 CPU @ 2.40GHz", ("avx512f", "avx2", "fma"), False),
], ids=["amx", "avx512-bf16", "avx2-only", "avx512f-without-bf16"])
def test_cpu_from_a_cpuinfo_text(text, model, flags, native):
    cpu = cpu_info(text, capability="AVX512")
    assert (cpu.model, cpu.capability, cpu.flags) == (model, "AVX512", flags)
    assert cpu.bf16_native is native
    assert bf16_native("cpu", cpu) is native
    assert cpu.lacks() == ("" if native else "no AMX or AVX512-BF16")
    assert cpu.describe() == f"{model}, torch ISA AVX512"


def test_torch_restricted_below_avx512_has_no_native_bf16():
    """ATEN_CPU_CAPABILITY=avx2 on an AMX CPU: torch runs AVX2 kernels, as it reports."""
    cpu = cpu_info(XEON_AMX, capability="AVX2")
    assert "amx_bf16" in cpu.flags and not cpu.bf16_native
    assert cpu.lacks() == "it has amx_bf16/avx512_bf16, but torch runs AVX2 kernels"


def test_no_cpuinfo_does_not_crash():
    """Not Linux: no /proc/cpuinfo; the model comes from the platform, no flags."""
    cpu = cpu_info("", capability="DEFAULT")
    assert cpu.model and cpu.flags == () and not cpu.bf16_native
    assert parse_cpuinfo("garbage\nwithout colons") == (None, set())


def test_flags_override_by_argument_and_environment(monkeypatch):
    assert cpu_info(XEON_AMX, "AVX512", flags="avx2,fma").flags == ("avx2", "fma")
    monkeypatch.setenv(FLAGS_ENV, AVX2_ONLY)
    cpu = cpu_info(XEON_AMX, capability="AVX512")
    assert cpu.flags == ("avx2", "fma") and cpu.source == FLAGS_ENV and not cpu.bf16_native
    assert cpu.record()["cpu_flags_from"] == FLAGS_ENV
    assert cpu_info(EPYC_AVX2, "AVX512", flags="amx_bf16").bf16_native  # the argument wins
    assert not bf16_native("cpu")  # this machine, as the environment describes it


def test_this_cpu_as_torch_sees_it():
    cpu = cpu_info()
    assert cpu.capability == torch.backends.cpu.get_cpu_capability()
    assert cpu.source == "/proc/cpuinfo" and "cpu_flags_from" not in cpu.record()
    assert describe("cpu") == (f"CPU {cpu.model} (torch ISA {cpu.capability}), bf16 native: "
                               f"{'yes' if cpu.bf16_native else 'no'}")


@pytest.mark.parametrize("capability, native", [
    ((6, 1), False), ((7, 0), False), ((7, 5), False), ((8, 0), True), ((8, 6), True),
    ((8, 9), True), ((9, 0), True), ((10, 0), True)])
def test_cuda_bf16_from_compute_capability_8_0(capability, native):
    assert cuda_bf16_native(capability) is native
