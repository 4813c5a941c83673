"""Precision that fits the hardware: what the CPU and GPU offer (ctoprl.hardware), the
refusal of ``--precision bf16`` where bf16 is emulated, its override, and the record of the
machine in config.json."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
import torch

from ctoprl.cli import main
from ctoprl.config import ConfigError, TrainConfig
from ctoprl.hardware import (
    FLAGS_ENV,
    CpuInfo,
    bf16_native,
    cpu_info,
    cuda_bf16_native,
    describe,
    parse_cpuinfo,
)
from ctoprl.process.device import WARNED_ENV, check_precision
from ctoprl.report.load import load_run
from ctoprl.runs.api import train
from ctoprl.trained.saved import load_model
from tests.helpers import PENDULUM_TD3, PENDULUM_TD3_CHECKPOINTED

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
def fresh_process(monkeypatch):
    """Each test as a fresh process: no warning printed yet, the CPU's own flags; torch's
    threads as they were."""
    monkeypatch.delenv(WARNED_ENV, raising=False)
    monkeypatch.delenv(FLAGS_ENV, raising=False)
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def run_main(capsys, argv: list[str]) -> tuple[int, list[str]]:
    capsys.readouterr()
    rc = main(argv)
    return rc, capsys.readouterr().err.strip().splitlines()


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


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


# --------------------------------------------------------------------------- the check
NATIVE = CpuInfo("Intel(R) Xeon(R) Platinum 8480+", "AVX512", ("amx_bf16", "avx512_bf16"))
EMULATED = CpuInfo("AMD EPYC", "AVX2", ("avx2", "fma"))
BF16 = TrainConfig(env="Pendulum-v1", precision="bf16")
ERROR = ("--precision bf16 is emulated on this CPU (AMD EPYC, torch ISA AVX2: no AMX or "
         "AVX512-BF16), about 45x slower than f32 (measured on an AVX2 EPYC); use "
         "--precision f32, or --allow-slow-bf16 to run bf16 anyway")


def test_bf16_where_native_and_f32_anywhere_pass_silently(capsys):
    check_precision([BF16], cpu=NATIVE)
    check_precision([TrainConfig(precision="f32")], cpu=EMULATED)
    assert capsys.readouterr().err == ""


def test_bf16_where_emulated_is_refused_unless_every_agent_allows_it(capsys):
    with pytest.raises(ConfigError) as info:
        check_precision([BF16], cpu=EMULATED)
    assert str(info.value) == ERROR
    allowed = TrainConfig(env="Pendulum-v1", precision="bf16", allow_slow_bf16=True)
    with pytest.raises(ConfigError):  # one agent of the stack without the override
        check_precision([allowed, BF16], cpu=EMULATED)
    with pytest.raises(ConfigError, match="resume it with --allow-slow-bf16 .a run keeps its "
                                          "--precision"):
        check_precision([BF16], cpu=EMULATED, resume=True)
    assert capsys.readouterr().err == ""
    check_precision([allowed, allowed], cpu=EMULATED)
    check_precision([allowed], cpu=EMULATED)  # once per process (and its workers)
    err = capsys.readouterr().err.splitlines()
    assert err == [f"ctoprl: warning: {ERROR.split('; use')[0]}; going on as "
                   "--allow-slow-bf16 asks"]


# --------------------------------------------------------------------------- the commands
def test_train_refuses_bf16_where_emulated_in_one_line_writing_nothing(tmp_path, capsys,
                                                                      monkeypatch):
    monkeypatch.setenv(FLAGS_ENV, AVX2_ONLY)
    out = tmp_path / "run"
    rc, err = run_main(capsys, ["train", "--out", str(out), *PENDULUM_TD3_CHECKPOINTED,
                                "--precision", "bf16"])
    assert rc == 2 and len(err) == 1, err
    cpu = cpu_info()
    assert err[0].startswith(f"ctoprl: error: --precision bf16 is emulated on this CPU "
                             f"({cpu.model}, torch ISA {cpu.capability}: ")
    for words in ("about 45x slower than f32 (measured on an AVX2 EPYC)", "--precision f32",
                  "--allow-slow-bf16"):
        assert words in err[0]
    assert list(tmp_path.iterdir()) == []
    # several agents (a stack and a pool) are refused the same way, before any work
    rc, err = run_main(capsys, ["train", "--out", str(out), *PENDULUM_TD3_CHECKPOINTED,
                                "--algo", "td3,ctop", "--seeds", "0-1", "--precision", "bf16"])
    assert rc == 2 and len(err) == 1 and "--allow-slow-bf16" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_the_sac_family_in_bf16_is_refused_where_emulated_and_trains_when_allowed(
        tmp_path, capsys, monkeypatch):
    """SAC and cTOP-SAC (two stacks): refused in one line, writing nothing; allowed, they
    train with bf16 hidden layers (the saved spec's precision), their alpha and entropy
    finite."""
    monkeypatch.setenv(FLAGS_ENV, AVX2_ONLY)
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), *PENDULUM_TD3, "--algo", "sac,ctop-sac", "--seeds",
            "0", "--processes", "1", "--n-quantiles", "3", "--log-every", "30", "--precision",
            "bf16"]
    rc, err = run_main(capsys, argv)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("ctoprl: error: --precision bf16 is emulated on this CPU")
    assert "--allow-slow-bf16" in err[0]
    assert list(tmp_path.iterdir()) == []
    rc, err = run_main(capsys, [*argv, "--allow-slow-bf16"])
    assert rc == 0, err
    assert [line for line in err if line.startswith("ctoprl: ")] == [
        f"ctoprl: warning: {ERROR.split('; use')[0]}; going on as --allow-slow-bf16 asks"
        .replace("AMD EPYC, torch ISA AVX2", f"{cpu_info().model}, torch ISA "
                 f"{cpu_info().capability}")], err
    for algo in ("sac", "ctop-sac"):
        run = out / "Pendulum-v1" / algo / "seed_0"
        model = load_model(run / "final_model.pt")
        assert model.spec.precision == "bf16" and model.spec.hidden_dtype == torch.bfloat16
        assert model.stacks["actor"].dtype == torch.float32  # the weights stay f32
        rows = list(csv.DictReader(open(run / "train.csv")))
        assert [int(r["env_step"]) for r in rows] == [30, 60], rows
        assert all(math.isfinite(float(r[k])) for r in rows for k in ("alpha", "entropy"))
        assert json.loads((run / "config.json").read_text())["config"]["precision"] == "bf16"


def test_the_python_api_refuses_bf16_where_emulated(tmp_path, monkeypatch):
    monkeypatch.setenv(FLAGS_ENV, AVX2_ONLY)
    config = TrainConfig(env="Pendulum-v1", algo="td3", total_steps=60, precision="bf16")
    with pytest.raises(ConfigError, match="--allow-slow-bf16"):
        train(config, tmp_path / "run", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_sweep_refuses_bf16_where_emulated(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(FLAGS_ENV, AVX2_ONLY)
    out = tmp_path / "sweep"
    argv = ["sweep", "--algos", "td3", "--envs", "Pendulum-v1", "--seeds", "0-1",
            "--total-steps", "60", "--precision", "bf16", "--out", str(out), "--dry-run",
            "--no-calibrate"]
    rc, err = run_main(capsys, argv)
    assert rc == 2 and len(err) == 1 and err[0].startswith("ctoprl: error: --precision bf16 "
                                                           "is emulated on this CPU"), err
    assert "--precision f32" in err[0] and "--allow-slow-bf16" in err[0]
    rc, err = run_main(capsys, [*argv, "--allow-slow-bf16"])
    assert rc == 0 and len(err) == 1 and err[0].startswith("ctoprl: warning: "), err
    assert not out.exists()


def test_the_override_warns_trains_records_and_a_resume_asks_again(tmp_path, capsys,
                                                                   monkeypatch):
    monkeypatch.setenv(FLAGS_ENV, AVX2_ONLY)
    out = tmp_path / "run"
    rc, err = run_main(capsys, ["train", "--out", str(out), *PENDULUM_TD3_CHECKPOINTED,
                                "--precision", "bf16", "--allow-slow-bf16"])
    assert rc == 0, err
    assert len(err) == 1 and err[0].startswith("ctoprl: warning: --precision bf16 is "
                                               "emulated on this CPU"), err
    assert "going on as --allow-slow-bf16 asks" in err[0]
    data = json.loads((out / "config.json").read_text())
    assert data["config"]["precision"] == "bf16" and data["config"]["allow_slow_bf16"] is True
    cpu = cpu_info()
    assert data["hardware"] == {"cpu": cpu.model, "cpu_capability": cpu.capability,
                                "cpu_flags": ["avx2", "fma"], "cpu_flags_from": FLAGS_ENV,
                                "bf16_native": False}
    assert load_run(out) is not None  # the report reads a config.json with "hardware"
    # a resume is refused without the override (it is the resuming command's, not the run's)
    before = snapshot(out)
    monkeypatch.delenv(WARNED_ENV)
    rc, err = run_main(capsys, ["train", "--resume", str(out), "--total-steps", "90",
                                "--no-progress"])
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("ctoprl: error: --precision bf16 is emulated on this CPU")
    assert "resume it with --allow-slow-bf16" in err[0]
    assert snapshot(out) == before
    rc, err = run_main(capsys, ["train", "--resume", str(out), "--total-steps", "90",
                                "--no-progress", "--allow-slow-bf16"])
    assert rc == 0 and len(err) == 1 and err[0].startswith("ctoprl: warning: "), err
    data = json.loads((out / "config.json").read_text())
    assert data["config"]["total_steps"] == 90
    assert data["resumed"][0]["hardware"]["bf16_native"] is False


def test_config_json_records_the_machine(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *PENDULUM_TD3_CHECKPOINTED]) == 0
    data = json.loads((out / "config.json").read_text())
    cpu = cpu_info()
    assert data["hardware"] == {"cpu": cpu.model, "cpu_capability": cpu.capability,
                                "cpu_flags": list(cpu.flags), "bf16_native": cpu.bf16_native}
    assert data["config"]["allow_slow_bf16"] is False
    assert load_run(out) is not None
