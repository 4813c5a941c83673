"""The device a run uses, and whether its precision fits it: ``--precision bf16`` where
bf16 matmuls are emulated (:mod:`ctoprl.hardware`) is refused before any work, unless
``--allow-slow-bf16``."""

from __future__ import annotations

import os
import sys

import torch

from ..config import ConfigError, TrainConfig
from ..hardware import CpuInfo, cpu_info, cuda_bf16_native

# What emulated bf16 cost: TD3 on Hopper-v5, ~6 env steps/s in bf16 against 269 in f32.
SLOW_BF16 = "about 45x slower than f32 (measured on an AVX2 EPYC)"
# Set once the warning is printed, so that this process and the workers it starts
# (they inherit its environment) print it once.
WARNED_ENV = "CTOPRL_SLOW_BF16_WARNED"


def resolve_device(name: str) -> torch.device:
    """The one device parser: ``auto`` (CUDA where there is one, else the CPU), or a torch
    device name; ConfigError (one line) for a name torch does not know or a CUDA device
    this machine lacks."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"--device {name!r} is no torch device (cpu or cuda)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name} was asked for but no CUDA device is available")
    return device


def bf16_emulated(device: torch.device, cpu: CpuInfo | None = None) -> str | None:
    """None where bf16 matmuls are native on ``device``, else where they are emulated and
    what it costs, in words (``emulated on this CPU (...), about 45x slower ...``)."""
    if device.type == "cuda":
        cap = torch.cuda.get_device_capability(device)
        if cuda_bf16_native(cap):
            return None
        return (f"emulated on this GPU ({torch.cuda.get_device_name(device)}, compute "
                f"capability {cap[0]}.{cap[1]}; native from 8.0), slower than f32")
    cpu = cpu or cpu_info()
    if cpu.bf16_native:
        return None
    return f"emulated on this CPU ({cpu.describe()}: {cpu.lacks()}), {SLOW_BF16}"


def check_precision(configs: list[TrainConfig], cpu: CpuInfo | None = None,
                    resume: bool = False) -> None:
    """Before any work: ConfigError (one line) for ``--precision bf16`` on a device where
    bf16 is emulated, unless every such config has ``allow_slow_bf16``; then one warning on
    stderr (once per process and the workers it starts). ``cpu``: the CPU to judge (else
    this one); ``resume``: the words of ``train --resume`` (a run keeps its precision).
    ``--device cuda`` without a GPU here is left to the machine that trains it (a Ray
    worker)."""
    asked = [c for c in configs if c.precision == "bf16"]
    for name in sorted({c.device for c in asked}):
        if name == "cuda" and not torch.cuda.is_available():
            continue
        why = bf16_emulated(resolve_device(name), cpu)
        if why is None:
            continue
        if not all(c.allow_slow_bf16 for c in asked if c.device == name):
            fix = ("resume it with --allow-slow-bf16 (a run keeps its --precision, f32 or "
                   "bf16), or on a machine where bf16 is native" if resume else
                   "use --precision f32, or --allow-slow-bf16 to run bf16 anyway")
            raise ConfigError(f"--precision bf16 is {why}; {fix}")
        if not os.environ.get(WARNED_ENV):
            print(f"ctoprl: warning: --precision bf16 is {why}; going on as "
                  "--allow-slow-bf16 asks", file=sys.stderr, flush=True)
            os.environ[WARNED_ENV] = "1"
