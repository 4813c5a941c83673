"""The resume rule itself (ctoprl.runs.resume): ``classify_run`` on run folders built by
hand (a config.json, a status.json and minimal valid checkpoints), and ``stack_disposition``
on stacks of them. No training runs here."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest

from ctoprl.config import ConfigError, TrainConfig
from ctoprl.runs.packing import StackJob
from ctoprl.runs.resume import classify_run, stack_disposition
from ctoprl.storage import checkpoints as ckpt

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


# --------------------------------------------------------------------------- stack_disposition
def job(*dirs: Path, totals: tuple[int, ...] | None = None) -> StackJob:
    totals = totals or (TOTAL,) * len(dirs)
    return StackJob([config(seed=k, total_steps=t).resolved() for k, t in enumerate(totals)],
                    list(dirs), threads=1)


def test_stack_disposition(tmp_path):
    def run(name, state, step, checkpoints, **status):
        return make_run(tmp_path / name, state, step, checkpoints, **status)

    a = run("a", "finished", TOTAL, (400, TOTAL))
    b = run("b", "finished", TOTAL, (400, TOTAL))
    s = run("s", "stopped", 300, (200, 300))
    assert stack_disposition(job(a, b)) == "skip"
    assert stack_disposition(job(a, s)) == "skip"  # finished and stopped: all done
    assert stack_disposition(job(a, b, totals=(TOTAL, 800))) == "resume"  # b is extended
    # "finished" without its final checkpoint (a kill after the status was written)
    early = run("early", "finished", TOTAL, (400,))
    assert stack_disposition(job(a, early)) == "resume"
    # nothing past a first checkpoint: started over
    none, first = run("none", "running", 150, ()), run("first", "running", 250, (200,))
    assert stack_disposition(job(none, first)) == "new"
    assert stack_disposition(job(none, run("none2", "interrupted", 50, ()))) == "new"
    # one member with two checkpoints, the other none: the common step is a resume's
    # business (which refuses the stack), not a fresh start
    two = run("two", "interrupted", 450, (200, 400))
    assert stack_disposition(job(none, two)) == "resume"
    assert stack_disposition(job(first, two)) == "resume"
