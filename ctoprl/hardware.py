"""What this machine offers a run: the CPU (its model, the instruction set torch dispatches
to, the flags that matter for bf16) and whether bf16 matmuls are native on a device.

bf16 matmuls are native on CPUs with AMX (``amx_bf16``) or AVX512-BF16 (``avx512_bf16``)
and on CUDA GPUs of compute capability 8.0 or more; elsewhere oneDNN emulates them, far
slower than f32. Imports torch and the standard library only.

For tests and what-ifs, ``CTOPRL_CPU_FLAGS`` replaces the CPU's flags as read from
/proc/cpuinfo (e.g. ``CTOPRL_CPU_FLAGS="avx2 fma"`` makes any CPU one without native bf16);
torch's own capability is never overridden: a CPU whose torch runs below AVX512 (e.g. with
``ATEN_CPU_CAPABILITY=avx2``) has no native bf16 as torch sees it, whatever its flags say.
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

FLAGS = ("amx_bf16", "avx512_bf16", "avx512f", "avx2", "fma")  # the flags recorded
BF16_FLAGS = ("amx_bf16", "avx512_bf16")  # either makes bf16 matmuls native on a CPU
FLAGS_ENV = "CTOPRL_CPU_FLAGS"
CPUINFO = Path("/proc/cpuinfo")
CUDA_BF16 = (8, 0)  # the compute capability from which CUDA GPUs have bf16 tensor cores


@dataclass(frozen=True)
class CpuInfo:
    """A CPU as a run sees it: ``capability`` is torch's
    (``torch.backends.cpu.get_cpu_capability()``: "DEFAULT", "AVX2", "AVX512", ...),
    ``flags`` those of :data:`FLAGS` it has, ``source`` where the flags came from."""

    model: str
    capability: str
    flags: tuple[str, ...]
    source: str = str(CPUINFO)

    @property
    def bf16_native(self) -> bool:
        """AMX or AVX512-BF16, with torch running AVX512 kernels."""
        return (any(f in self.flags for f in BF16_FLAGS)
                and self.capability.upper().startswith("AVX512"))

    def describe(self) -> str:
        """``AMD EPYC, torch ISA AVX2``."""
        return f"{self.model}, torch ISA {self.capability}"

    def lacks(self) -> str:
        """Why bf16 is not native here, in words ("" where it is)."""
        if self.bf16_native:
            return ""
        if any(f in self.flags for f in BF16_FLAGS):
            have = "/".join(f for f in BF16_FLAGS if f in self.flags)
            return f"it has {have}, but torch runs {self.capability} kernels"
        return "no AMX or AVX512-BF16"

    def record(self) -> dict[str, Any]:
        """The CPU's entry of a run's config.json."""
        found = {"cpu": self.model, "cpu_capability": self.capability,
                 "cpu_flags": list(self.flags)}
        if self.source != str(CPUINFO):
            found["cpu_flags_from"] = self.source
        return found


def parse_cpuinfo(text: str) -> tuple[str | None, set[str]]:
    """(model name, flags) of the first processor in a /proc/cpuinfo text."""
    model, flags = None, None
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip().lower()
        if key == "model name" and model is None:
            model = value.strip() or None
        elif key in ("flags", "features") and flags is None:  # x86 / ARM
            flags = set(value.split())
    return model, flags or set()


def _read_cpuinfo() -> str:
    try:
        return CPUINFO.read_text(errors="replace")
    except OSError:  # not Linux, or no /proc
        return ""


def cpu_info(cpuinfo: str | None = None, capability: str | None = None,
             flags: str | None = None) -> CpuInfo:
    """This CPU, or the one described by ``cpuinfo`` (a /proc/cpuinfo text), ``capability``
    (torch's word for it) and ``flags`` (a space- or comma-separated flag text that
    replaces cpuinfo's; unset: ``$CTOPRL_CPU_FLAGS`` when set)."""
    model, found = parse_cpuinfo(_read_cpuinfo() if cpuinfo is None else cpuinfo)
    source = str(CPUINFO) if cpuinfo is None else "given"
    if flags is None and os.environ.get(FLAGS_ENV) is not None:
        flags, source = os.environ[FLAGS_ENV], FLAGS_ENV
    elif flags is not None:
        source = "given"
    if flags is not None:
        found = set(flags.replace(",", " ").split())
    if capability is None:
        capability = torch.backends.cpu.get_cpu_capability()
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    return CpuInfo(model, capability, tuple(f for f in FLAGS if f in found), source)


def cuda_bf16_native(capability: tuple[int, int]) -> bool:
    """A CUDA GPU of this compute capability has bf16 tensor cores (8.0, Ampere, on)."""
    return tuple(capability) >= CUDA_BF16


def bf16_native(device: str | torch.device = "cpu", cpu: CpuInfo | None = None) -> bool:
    """Whether bf16 matmuls are native on ``device`` ("cpu", "cuda", "cuda:1", ...; on the
    CPU ``cpu``, else this one)."""
    device = torch.device(device)
    if device.type == "cuda":
        return cuda_bf16_native(torch.cuda.get_device_capability(device))
    return device.type == "cpu" and (cpu or cpu_info()).bf16_native


def hardware_record(device: str | torch.device = "cpu") -> dict[str, Any]:
    """What a run's config.json records of the machine: the CPU, whether bf16 is native on
    the run's device and, on a CUDA device, its name and compute capability."""
    device, cpu = torch.device(device), cpu_info()
    found = {**cpu.record(), "bf16_native": bf16_native(device, cpu)}
    if device.type == "cuda":
        found["cuda"] = {"name": torch.cuda.get_device_name(device),
                         "capability": list(torch.cuda.get_device_capability(device))}
    return found


def describe(device: str | torch.device = "cpu") -> str:
    """One line for a header: ``AMD EPYC (torch ISA AVX2), bf16 native: no``; on a CUDA
    device the GPU and its compute capability first."""
    device, cpu = torch.device(device), cpu_info()
    where = f"CPU {cpu.model} (torch ISA {cpu.capability})"
    if device.type == "cuda":
        major, minor = torch.cuda.get_device_capability(device)
        where = (f"GPU {torch.cuda.get_device_name(device)} (compute capability "
                 f"{major}.{minor}), {where}")
    return f"{where}, bf16 native: {'yes' if bf16_native(device, cpu) else 'no'}"
