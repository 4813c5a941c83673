"""Fixtures shared by the test modules (plain helpers and the tiny configs are in
tests/helpers.py)."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
import torch

from tests.helpers import (
    HOPPER_CTOP_300,
    RESUME_ALGOS,
    RESUME_EVAL,
    RESUME_EVERY,
    RESUME_MULTI,
    finish,
    forked_run,
    kill_after,
    launch,
)

# The pytest process's torch runs one thread, as every run the tests make (``--threads 1``,
# ``threads=1``): in-process results equal the subprocesses' bit for bit whatever ran
# before, and two pytest-xdist workers do not oversubscribe the cores.
TEST_THREADS = 1


def pytest_configure(config):
    torch.set_num_threads(TEST_THREADS)
    # A suite started in the background by a non-interactive shell inherits SIGINT ignored,
    # and so would every run it launches (ctoprl leaves an ignored signal ignored): the
    # signal tests send SIGINT as a terminal's Ctrl-C does, to runs that take it.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


# The heaviest test files, heaviest first (their seconds in a fresh clone's cold run). With
# ``--dist loadfile --no-loadscope-reorder`` (``make test``) pytest-xdist hands files to the
# workers in collection order, one at a time as each runs dry: the long ones start first and
# the workers end together (longest-processing-time first), where xdist's own order (most
# tests first) left one worker idle for the last minute. test_training.py's learning tests
# come before the other compiled tests, which load their graphs (tests/helpers.py's
# COMPILED_TD3) from the cache. ``make test-random`` keeps its random order.
HEAVY_FIRST = (
    "test_sweep.py", "test_faults.py", "test_training.py", "test_sac_training.py",
    "test_checkpoint.py", "test_sac_math.py", "test_compiled.py", "test_progress.py",
    "test_dmc.py", "test_wandb.py", "test_learner.py", "test_video.py", "test_grid_axes.py",
    "test_stack_policy.py", "test_spsa_variants.py",
)


def pytest_collection_modifyitems(config, items):
    missing = [name for name in HEAVY_FIRST if not (Path(__file__).parent / name).is_file()]
    if missing:
        raise pytest.UsageError(f"tests/conftest.py HEAVY_FIRST names no file {missing}")
    if not config.pluginmanager.is_blocked("randomly"):
        return  # pytest-randomly's shuffled order is the point of that run
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole


@pytest.fixture(autouse=True)
def _threads_as_they_were():
    """Every test starts at TEST_THREADS: one that sets torch's threads (``train`` does)
    leaves nothing to the next."""
    yield
    if torch.get_num_threads() != TEST_THREADS:
        torch.set_num_threads(TEST_THREADS)


@pytest.fixture
def restore_threads():
    """torch's thread count as it was before the test (``--threads`` sets it)."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def hopper_run(tmp_path_factory) -> Path:
    """One tiny real cTOP run on Hopper-v5 (helpers.HOPPER_CTOP_300), trained through the
    command line in a subprocess; tests that change it work on a copy."""
    out = tmp_path_factory.mktemp("hopper") / "run"
    proc = forked_run(*HOPPER_CTOP_300, "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


# --------------------------------------------------------------------------- resumed runs
# The reference runs of tests/test_checkpoint*.py, made once: a solo cTOP run, and a
# multi-agent run (cTOP + TOP-TD3 as one stack, then TD3, in one process), each started
# beside a twin SIGKILLed after a checkpoint (the multi-agent twin dies in its first
# stack, before TD3 has started); and a solo TD3 run.


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    ref, killed = root / "ref", root / "killed"
    mref, mkilled, tref = root / "mref", root / "mkilled", root / "tref"
    multi = ("--processes", "1", "--buffer-size", "250")  # a ring that wraps
    p_ref, p_kill = launch(ref), launch(killed)
    kill_after(p_kill, killed / "checkpoints" / f"step_{RESUME_EVERY}.pt", killed / "evals.csv",
               RESUME_EVERY + RESUME_EVAL)
    p_mref = launch(mref, *multi, algo=RESUME_ALGOS)
    finish(p_ref)
    p_mkill = launch(mkilled, *multi, algo=RESUME_ALGOS)
    kill_after(p_mkill, mkilled / RESUME_MULTI[1] / "checkpoints" / f"step_{RESUME_EVERY}.pt",
               mkilled / RESUME_MULTI[1] / "evals.csv", RESUME_EVERY + RESUME_EVAL)
    p_tref = launch(tref, algo="td3")
    finish(p_mref)
    finish(p_tref)
    return {"ref": ref, "killed": killed, "mref": mref, "mkilled": mkilled, "root": root,
            "tref": tref}
