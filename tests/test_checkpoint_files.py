"""Checkpoint files on their own (ctoprl.storage.checkpoints): ``prune_checkpoints`` keeps
the newest steps and exactly the replay chunks they need, ``group_checkpoints`` finds a
stack's newest common step and falls back past a damaged file. The checkpoints are built
by hand, each listing the chunks of its replay as a real one does."""

from __future__ import annotations

import fractions
from pathlib import Path

import pytest
import torch

from ctoprl.storage import checkpoints as ckpt

EVERY = 200


def write_step(run_dir: Path, step: int, capacity: int) -> None:
    """A checkpoint of ``step`` whose replay holds transitions [step - size, step), with
    a chunk per checkpoint interval, as the trainer writes them."""
    size = min(step, capacity)
    starts = range(0, step, EVERY)
    chunks = [[a, a + EVERY] for a in starts if a + EVERY > step - size]
    ckpt.write_checkpoint(ckpt.checkpoint_path(run_dir, step), {
        "format": ckpt.CHECKPOINT_FORMAT, "env_step": step,
        "replay": {"size": size, "chunks": chunks}})
    a = step - EVERY
    ckpt.write_checkpoint(ckpt.chunk_path(run_dir, a, step), {
        "format": ckpt.REPLAY_FORMAT, "start": a, "end": step, "obs": torch.zeros(EVERY, 1)})


def make_agent(run_dir: Path, steps: tuple[int, ...], capacity: int) -> Path:
    for step in steps:
        write_step(run_dir, step, capacity)
    return run_dir


def names(run_dir: Path) -> list[str]:
    return sorted(p.name for p in ckpt.checkpoint_dir(run_dir).iterdir())


# --------------------------------------------------------------------------- pruning
def test_pruning_keeps_the_newest_two_steps_and_the_chunks_they_need(tmp_path):
    run = make_agent(tmp_path / "run", (200, 400, 600, 800), capacity=EVERY)
    (ckpt.checkpoint_dir(run) / "step_1000.pt.tmp").write_bytes(b"half")  # a stale write
    ckpt.prune_checkpoints(run, capacity=EVERY)
    # 800 needs transitions 600..799, 600 needs 400..599: two chunks, nothing older
    assert names(run) == ["replay_400-600.pt", "replay_600-800.pt", "step_600.pt",
                          "step_800.pt"]
    for step in (600, 800):  # and they read back whole, with every chunk they list
        payload = ckpt.read_agent_checkpoint(run, step)
        assert ckpt.needed_chunks(payload) == [(step - EVERY, step)]
    assert ckpt.KEEP_CHECKPOINTS == 2


def test_a_larger_ring_keeps_the_chunks_that_overlap_it(tmp_path):
    run = make_agent(tmp_path / "run", (200, 400, 600, 800), capacity=250)
    ckpt.prune_checkpoints(run, capacity=250)
    # 600 needs 350..599 (chunks 200-400 and 400-600), 800 needs 550..799
    assert names(run) == ["replay_200-400.pt", "replay_400-600.pt", "replay_600-800.pt",
                          "step_600.pt", "step_800.pt"]
    needed = {c for s in (600, 800) for c in ckpt.needed_chunks(ckpt.read_agent_checkpoint(run, s))}
    assert needed == {(a, b) for a, b, _ in ckpt.list_chunks(run)}


def test_pruning_after_a_resume_drops_what_comes_after_its_step(tmp_path):
    run = make_agent(tmp_path / "run", (200, 400, 600, 800), capacity=EVERY)
    ckpt.prune_checkpoints(run, newer_than=400, capacity=EVERY)
    assert names(run) == ["replay_0-200.pt", "replay_200-400.pt", "step_200.pt",
                          "step_400.pt"]
    # without a capacity: every chunk that ends by a kept step stays
    run = make_agent(tmp_path / "other", (200, 400, 600, 800), capacity=EVERY)
    ckpt.prune_checkpoints(run, keep=1)
    assert [s for s, _ in ckpt.list_checkpoints(run)] == [800]
    assert [(a, b) for a, b, _ in ckpt.list_chunks(run)] == [(0, 200), (200, 400), (400, 600),
                                                             (600, 800)]
    ckpt.prune_checkpoints(tmp_path / "no-such-run")  # nothing to prune: no error


# --------------------------------------------------------------------------- groups
def test_a_stack_resumes_from_the_newest_step_all_its_members_hold(tmp_path):
    a = make_agent(tmp_path / "a", (200, 400, 600), capacity=EVERY)
    b = make_agent(tmp_path / "b", (200, 400), capacity=EVERY)  # killed before its 600
    warnings = []
    step, payloads = ckpt.group_checkpoints([a, b], warn=warnings.append)
    assert step == 400 and [p["env_step"] for p in payloads] == [400, 400]
    assert warnings == []


def test_a_damaged_file_falls_back_to_an_older_common_step(tmp_path):
    a = make_agent(tmp_path / "a", (200, 400), capacity=EVERY)
    b = make_agent(tmp_path / "b", (200, 400), capacity=EVERY)
    damaged = ckpt.chunk_path(b, 200, 400)
    damaged.write_bytes(damaged.read_bytes()[:60])
    warnings = []
    step, payloads = ckpt.group_checkpoints([a, b], warn=warnings.append)
    assert step == 200 and [p["env_step"] for p in payloads] == [200, 200]
    assert len(warnings) == 1 and str(damaged) in warnings[0]
    assert warnings[0].endswith("; falling back to the checkpoint of step 200")
    # the older step damaged too: a one-line error naming the first damaged file
    ckpt.checkpoint_path(a, 200).write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt.CheckpointError) as info:
        ckpt.group_checkpoints([a, b], warn=warnings.append)
    assert str(info.value).startswith("no valid checkpoint to resume from: ")
    assert str(damaged) in str(info.value) and "\n" not in str(info.value)
    assert warnings[-1].endswith("no older checkpoint to fall back to")


def test_groups_without_a_common_step_or_with_a_refused_file(tmp_path):
    a = make_agent(tmp_path / "a", (200,), capacity=EVERY)
    b = make_agent(tmp_path / "b", (400,), capacity=400)
    with pytest.raises(ckpt.CheckpointError, match="share no env step"):
        ckpt.group_checkpoints([a, b])
    (tmp_path / "c").mkdir()
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint in .*cannot be resumed"):
        ckpt.group_checkpoints([a, tmp_path / "c"])
    # a file that would unpickle something other than plain data is refused, not skipped
    c = make_agent(tmp_path / "d", (200, 400), capacity=EVERY)
    e = make_agent(tmp_path / "e", (200, 400), capacity=EVERY)
    torch.save({"format": ckpt.CHECKPOINT_FORMAT, "x": fractions.Fraction(1, 3)},
               ckpt.checkpoint_path(e, 400))
    with pytest.raises(ckpt.UnsafeFileError, match="fractions.Fraction"):
        ckpt.group_checkpoints([c, e], warn=pytest.fail)
