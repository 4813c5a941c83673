"""The resume rule itself (ctoprl.runs.resume): ``classify_run`` on run folders built by
hand (a config.json, a status.json and minimal valid checkpoints), and ``plan_stacks``, the
one rule for a stack built on it (through ``plan_runs``, the one planner), on stacks of
them. No training runs here."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest

from ctoprl.config import ConfigError, TrainConfig
from ctoprl.runs.packing import Disposition, StackJob
from ctoprl.runs.resume import classify_run, plan_runs
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.runfolder import read_status, running_elsewhere
from ctoprl.training.trainer import Trainer

TOTAL = 600


def config(**changes) -> TrainConfig:
    return TrainConfig(**{"algo": "ctop", "env": "Pendulum-v1", "seed": 0,
                          "total_steps": TOTAL, "checkpoint_every": 200, **changes})


def write_checkpoint(run_dir: Path, step: int) -> Path:
    """The smallest checkpoint that reads back as valid: an empty replay, no chunks."""
    path = ckpt.checkpoint_path(run_dir, step)
    ckpt.write_checkpoint(path, {"format": ckpt.CHECKPOINT_FORMAT, "env_step": step,
                                 "replay": {"size": 0, "chunks": []}})
    return path


def make_run(folder: Path, state: str, env_step: int, checkpoints: tuple[int, ...] = (),
             saved: TrainConfig | None = None, **status) -> Path:
    folder.mkdir(parents=True)
    cfg = (saved or config()).resolved()
    (folder / "config.json").write_text(json.dumps({"config": cfg.to_dict()}))
    (folder / "status.json").write_text(json.dumps(
        {"state": state, "env_step": env_step, "total_steps": cfg.total_steps, **status}))
    for step in checkpoints:
        write_checkpoint(folder, step)
    return folder


def decide(run_dir: Path, cfg: TrainConfig | None = None, overwrite: bool = False):
    d = classify_run((cfg or config()).resolved(), run_dir, overwrite)
    return d.disposition, d.reason, d.step


# --------------------------------------------------------------------------- classify_run
def test_no_run_there_is_new(tmp_path):
    assert decide(tmp_path / "absent") == ("new", "", 0)
    (tmp_path / "empty").mkdir()
    assert decide(tmp_path / "empty") == ("new", "", 0)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        decide(tmp_path / "file")


def test_finished_and_stopped_runs_are_skipped(tmp_path):
    done = make_run(tmp_path / "done", "finished", TOTAL, (400, TOTAL))
    assert decide(done) == ("skip", "finished", TOTAL)
    # stopped by an evaluation hook: done, even when asked for a longer run
    stop = make_run(tmp_path / "stop", "stopped", 300, (200, 300), message="target reached")
    assert decide(stop) == ("skip", "stopped: target reached", 300)
    assert decide(stop, config(total_steps=2 * TOTAL)) == ("skip", "stopped: target reached",
                                                           300)


def test_a_finished_run_asked_for_more_steps_resumes_from_its_newest_checkpoint(tmp_path):
    run = make_run(tmp_path / "run", "finished", TOTAL, (400, TOTAL))
    assert decide(run, config(total_steps=800)) == ("resume", "extend", TOTAL)
    bare = make_run(tmp_path / "bare", "finished", TOTAL)
    assert decide(bare, config(total_steps=800)) == ("redo", "finished, no checkpoint", 0)


def test_interrupted_and_killed_runs_resume_from_their_newest_valid_checkpoint(tmp_path):
    run = make_run(tmp_path / "run", "interrupted", 450, (200, 400))
    assert decide(run) == ("resume", "interrupted", 400)
    # a damaged newest checkpoint is passed over for the one before
    newest = ckpt.checkpoint_path(run, 400)
    newest.write_bytes(newest.read_bytes()[:50])
    assert decide(run) == ("resume", "interrupted", 200)
    # "running" but its process is gone (here: no pid): killed
    killed = make_run(tmp_path / "killed", "running", 250, (200,))
    assert decide(killed) == ("resume", "killed", 200)


def test_no_valid_checkpoint_or_a_failed_run_is_redone(tmp_path):
    run = make_run(tmp_path / "run", "interrupted", 150)
    assert decide(run) == ("redo", "interrupted, no checkpoint", 0)
    killed = make_run(tmp_path / "killed", "running", 150, (200,))
    ckpt.checkpoint_path(killed, 200).write_bytes(b"garbage")
    assert decide(killed) == ("redo", "running, no checkpoint", 0)
    failed = make_run(tmp_path / "failed", "failed", 450, (200, 400), message="disk full")
    assert decide(failed) == ("redo", "failed: disk full", 0)  # its checkpoints are not used
    garbled = make_run(tmp_path / "garbled", "interrupted", 450, (400,))
    (garbled / "config.json").write_text("{not json")
    assert decide(garbled) == ("redo", "no readable config.json", 0)
    assert decide(make_run(tmp_path / "again", "finished", TOTAL, (TOTAL,)),
                  overwrite=True) == ("redo", "--overwrite", 0)


def test_a_resume_keeps_the_execution_options_its_checkpoints_were_written_with(tmp_path):
    run = make_run(tmp_path / "run", "interrupted", 450, (400,),
                   saved=config(checkpoint_every=100))
    decision = classify_run(config(checkpoint_every=300).resolved(), run)
    assert (decision.disposition, decision.step) == ("resume", 400)
    assert decision.config.checkpoint_every == 100


def test_another_config_a_longer_run_or_a_live_process_is_refused(tmp_path):
    run = make_run(tmp_path / "run", "interrupted", 450, (400,))
    with pytest.raises(ConfigError, match=r"holds a run with other options: .*--seed"):
        decide(run, config(seed=1))
    with pytest.raises(ConfigError, match="holds a run with other options"):
        decide(run, config(algo="td3"))
    with pytest.raises(ConfigError, match=r"holds a longer run \(--total-steps 600\)"):
        decide(run, config(total_steps=400))
    live = make_run(tmp_path / "live", "running", 450, (400,), pid=os.getppid(),
                    host=socket.gethostname())
    with pytest.raises(ConfigError, match=f"being trained by process {os.getppid()}"):
        decide(live)


def test_one_liveness_rule_for_the_planner_and_a_resumed_trainer(tmp_path):
    """runfolder.running_elsewhere is the rule: a live writer on this host keeps both the
    planner and Trainer.resumed off; this process's own status does not; another host's
    status counts as live for the trainer (it holds no lock) and is left to the run locks
    by the planner."""
    here, other = socket.gethostname(), socket.gethostname() + "-elsewhere"
    live = make_run(tmp_path / "live", "running", 450, (400,), pid=os.getppid(), host=here)
    mine = make_run(tmp_path / "mine", "running", 450, (400,), pid=os.getpid(), host=here)
    remote = make_run(tmp_path / "remote", "running", 450, (400,), pid=1, host=other)
    assert [running_elsewhere(read_status(r)) for r in (live, mine, remote)] == [
        True, False, False]
    assert [running_elsewhere(read_status(r), remote_counts=True)
            for r in (live, mine, remote)] == [True, False, True]
    assert decide(remote)[0] == Disposition.RESUME  # the planner: the lock decides
    for run in (live, remote):  # in the planner's words (storage.runfolder.check_not_running)
        with pytest.raises(ConfigError, match=r"is being trained by process \d+; stop it "
                                              "before training it again"):
            Trainer.resumed([config().resolved()], [run])


# --------------------------------------------------------------------------- plan_stacks
def member(folder: Path, seed: int, state: str, env_step: int,
           checkpoints: tuple[int, ...] = (), **status) -> Path:
    """A run of agent ``seed`` of one stack (its config.json names that seed)."""
    return make_run(folder, state, env_step, checkpoints, saved=config(seed=seed), **status)


def plan(*dirs: Path, totals: tuple[int, ...] | None = None, threads: int | None = None):
    """The stacks the one rule makes of one stack of ``dirs`` (a folder's seed: its
    config.json's; a folder without one: its place in the stack)."""
    totals = totals or (TOTAL,) * len(dirs)
    seeds = [json.loads((d / "config.json").read_text())["config"]["seed"] if d.is_dir()
             else k for k, d in enumerate(dirs)]
    stack = StackJob([config(seed=s, total_steps=t).resolved() for s, t in zip(seeds, totals)],
                     list(dirs), threads=2)
    _, jobs = plan_runs([stack], threads=threads)
    return [([c.seed for c in j.configs], j.disposition, j.step, j.threads) for j in jobs]


def test_done_members_leave_the_stack_and_the_rest_resume_together(tmp_path):
    done = member(tmp_path / "done", 0, "finished", TOTAL, (400, TOTAL))
    stop = member(tmp_path / "stop", 1, "stopped", 300, (200, 300), message="target")
    assert plan(done, stop) == []  # all done: nothing to run
    a = member(tmp_path / "a", 2, "interrupted", 450, (200, 400))
    b = member(tmp_path / "b", 3, "running", 430, (200, 400))  # killed
    assert plan(done, stop, a, b) == [([2, 3], "resume", 400, 2)]
    # a finished member asked for more steps goes on from its final checkpoint
    more = member(tmp_path / "more", 1, "finished", TOTAL, (400, TOTAL))
    assert plan(done, more, totals=(TOTAL, 800)) == [([1], "resume", TOTAL, 2)]


def test_a_failed_or_corrupt_member_is_trained_again_apart_from_the_others(tmp_path):
    failed = member(tmp_path / "failed", 0, "failed", 450, (200, 400), message="diverged")
    ok = member(tmp_path / "ok", 1, "interrupted", 450, (200, 400))
    lost = member(tmp_path / "lost", 2, "interrupted", 450, (400,))
    ckpt.checkpoint_path(lost, 400).write_bytes(b"garbage")  # its only checkpoint: corrupt
    assert plan(failed, ok, lost) == [([0, 2], "redo", 0, 2), ([1], "resume", 400, 2)]
    # a damaged newest checkpoint of one member: the stack stays whole and goes on from
    # the step before, the newest that every member holds intact
    older = member(tmp_path / "older", 3, "interrupted", 450, (200, 400))
    newest = ckpt.checkpoint_path(older, 400)
    newest.write_bytes(newest.read_bytes()[:50])
    runs = {d: classify_run(config(seed=s).resolved(), d) for s, d in ((1, ok), (3, older))}
    assert [r.step for r in runs.values()] == [400, 200]
    assert plan(ok, older) == [([1, 3], "resume", 200, 2)]


def test_members_resume_together_from_their_newest_common_step_or_apart(tmp_path):
    """Killed while the stack wrote its checkpoint of step 400: one member holds it, the
    other not yet; they go on together from 200. Holding no step in common (each resumed
    alone before), each goes on from its own."""
    ahead = member(tmp_path / "ahead", 0, "running", 410, (200, 400))
    behind = member(tmp_path / "behind", 1, "running", 410, (200,))
    assert plan(ahead, behind) == [([0, 1], "resume", 200, 2)]
    alone = member(tmp_path / "alone", 2, "interrupted", 450, (400,))
    apart = member(tmp_path / "apart", 3, "interrupted", 250, (200,))
    assert plan(alone, apart) == [([2], "resume", 400, 2), ([3], "resume", 200, 2)]


def test_a_member_without_checkpoint_beside_one_with_two_is_redone_not_refused(tmp_path):
    """The bug of the old list-based rule: it said "resume" for this stack, and the resume
    then refused it, since the first member holds no checkpoint."""
    none = member(tmp_path / "none", 0, "running", 150)
    two = member(tmp_path / "two", 1, "interrupted", 450, (200, 400))
    assert plan(none, two) == [([0], "redo", 0, 2), ([1], "resume", 400, 2)]
    # killed before any checkpoint, or not started at all: from scratch, together
    first = member(tmp_path / "first", 1, "interrupted", 50)
    assert plan(none, first, tmp_path / "absent", threads=1) == [([0, 1, 2], "redo", 0, 1)]
    assert plan(tmp_path / "absent", tmp_path / "absent2") == [([0, 1], "new", 0, 2)]
