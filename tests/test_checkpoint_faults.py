"""Checkpoints under faults (issue 4): a kill or a full disk while a checkpoint or a log is
written, and damaged checkpoint files and replay chunks: the last good checkpoint stays
and a resume repeats the uninterrupted run.

Runs are tiny (helpers.HOPPER_RESUME); the reference runs are the ``runs`` fixture of
conftest.py.
"""

from __future__ import annotations

import errno
import io
import json

import pytest

from ctoprl.cli import main as cli_main
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.logs import CsvLog
from ctoprl.storage.runfolder import read_status
from ctoprl.training.api import configure_torch
from ctoprl.training.trainer import OutputError, Trainer
from tests.helpers import RESUME_EVAL as EVAL
from tests.helpers import RESUME_EVERY as EVERY
from tests.helpers import RESUME_TOTAL as TOTAL
from tests.helpers import (
    assert_same_run,
    copy_run,
    quiet_train,
    without_wall,
)
from tests.helpers import resume_args as cli_args
from tests.helpers import resume_config as config


class SimulatedKill(BaseException):
    """Ends the process's work as a SIGKILL would: no cleanup code runs."""


def faulty_dump(monkeypatch, on_call: int, error: BaseException):
    """From the ``on_call``-th step file on, write half of its bytes, then fail."""
    real, calls = ckpt._dump, [0]

    def dump(payload, file):
        if payload["format"] != ckpt.CHECKPOINT_FORMAT:  # a replay chunk
            return real(payload, file)
        calls[0] += 1
        if calls[0] < on_call:
            return real(payload, file)
        buffer = io.BytesIO()
        real(payload, buffer)
        file.write(buffer.getvalue()[: len(buffer.getvalue()) // 2])
        file.flush()
        raise error

    monkeypatch.setattr(ckpt, "_dump", dump)


def test_kill_while_writing_leaves_previous_checkpoint(runs, tmp_path, monkeypatch):
    out = tmp_path / "run"
    faulty_dump(monkeypatch, 2, SimulatedKill())
    configure_torch(config())  # as train() does: one thread, as the reference ran
    trainer = Trainer.fresh([config()], [out], progress=False, tensorboard=False)
    with pytest.raises(SimulatedKill):
        trainer.run()
    for agent in trainer.agents:
        agent.logger.close()
    assert (out / "checkpoints" / f"step_{2 * EVERY}.pt.tmp").exists()  # half written
    assert ckpt.latest_checkpoint(out) == (EVERY, ckpt.checkpoint_path(out, EVERY))
    monkeypatch.undo()
    quiet_train(config(), out, resume=True)
    assert_same_run(runs["ref"], out)
    assert not list((out / "checkpoints").glob("*.tmp"))
    assert [(a, b) for a, b, _ in ckpt.list_chunks(out)] == [(0, 200), (200, 400), (400, 600)]


def test_full_disk_during_checkpoint_fails_run_and_keeps_last_good(runs, tmp_path,
                                                                   monkeypatch):
    out = tmp_path / "run"
    faulty_dump(monkeypatch, 2, OSError(errno.ENOSPC, "No space left on device"))
    with pytest.raises(OutputError, match="No space left"):
        quiet_train(config(), out)
    status = read_status(out)
    assert status["state"] == "failed" and "No space left" in status["message"]
    assert not list((out / "checkpoints").glob("*.tmp"))  # the partial file is removed
    assert ckpt.latest_checkpoint(out) == (EVERY, ckpt.checkpoint_path(out, EVERY))
    monkeypatch.undo()
    quiet_train(config(), out, resume=True)  # a failed run resumes from its last good one
    assert_same_run(runs["ref"], out)


def test_full_disk_during_log_write_stops_run(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    real = CsvLog.write

    def write(self, row):
        if int(row.get("env_step", 0)) > EVERY + 50:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, row)

    monkeypatch.setattr(CsvLog, "write", write)
    code = cli_main(["train", "--out", str(out), "--algo", "ctop", *cli_args()])
    err = capsys.readouterr().err
    assert code == 1
    assert err.strip().splitlines() == [err.strip()] and "No space left" in err
    assert "Traceback" not in err
    assert read_status(out)["state"] == "failed"
    assert ckpt.latest_checkpoint(out) == (EVERY, ckpt.checkpoint_path(out, EVERY))


def test_finished_run_extends_and_corrupt_checkpoint_falls_back(runs, tmp_path, capsys):
    longer = ["--total-steps", str(TOTAL + 2 * EVAL), "--no-progress"]
    # a finished run resumed with a larger total_steps goes on from its final checkpoint
    ext = copy_run(runs["ref"], tmp_path / "ext")
    assert cli_main(["train", "--resume", str(ext), *longer]) == 0
    ref_rows, rows = without_wall(runs["ref"] / "evals.csv"), without_wall(ext / "evals.csv")
    assert rows[: len(ref_rows)] == ref_rows
    assert [r[0] for r in rows[len(ref_rows):]] == [str(TOTAL + EVAL), str(TOTAL + 2 * EVAL)]
    status = read_status(ext)
    assert status["state"] == "finished" and status["total_steps"] == TOTAL + 2 * EVAL
    saved = json.loads((ext / "config.json").read_text())
    assert saved["config"]["total_steps"] == TOTAL + 2 * EVAL and saved["resumed"]

    # the same with its newest checkpoint truncated: a warning naming the file, and the
    # run is redone from the previous checkpoint, to the same result
    run = copy_run(runs["ref"], tmp_path / "run")
    newest = ckpt.checkpoint_path(run, TOTAL)
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 2])
    with pytest.raises(ckpt.CheckpointError, match=f"step_{TOTAL}.pt"):
        ckpt.read_checkpoint(newest)
    assert ckpt.latest_checkpoint(run) == (TOTAL - EVERY,
                                           ckpt.checkpoint_path(run, TOTAL - EVERY))
    capsys.readouterr()
    assert cli_main(["train", "--resume", str(run), *longer]) == 0
    err = capsys.readouterr().err
    assert str(newest) in err and "falling back" in err and "Traceback" not in err
    assert_same_run(ext, run)

    # a damaged replay chunk is named too
    (newer, _), (older, _) = ckpt.list_checkpoints(run)
    chunk = ckpt.list_chunks(run)[0][2]
    damaged = copy_run(run, tmp_path / "chunk")
    (damaged / "checkpoints" / chunk.name).write_bytes(chunk.read_bytes()[:100])
    with pytest.raises(ckpt.CheckpointError, match=chunk.name):
        ckpt.read_agent_checkpoint(damaged, older)
    assert ckpt.latest_checkpoint(damaged) is None

    # damage both: a flipped byte inside a record, and garbage: a one-line error
    path = ckpt.checkpoint_path(run, older)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        ckpt.read_checkpoint(path)
    ckpt.checkpoint_path(run, newer).write_bytes(b"not a checkpoint")
    (run / "status.json").write_text(json.dumps({"state": "interrupted"}))
    assert ckpt.latest_checkpoint(run) is None
    # no intact checkpoint left: the one rule of `train --resume` and `sweep`
    # (ctoprl.runs.resume) trains the run again from scratch, and says so
    capsys.readouterr()
    assert cli_main(["train", "--resume", str(run), "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "nothing to resume" in out and "(interrupted, no checkpoint)" in out, out
    assert "ctoprl: error" not in err and "Traceback" not in err
    status = read_status(run)
    assert (status["state"], status["env_step"]) == ("finished", TOTAL + 2 * EVAL)
    assert [r[0] for r in without_wall(run / "evals.csv")] == \
        [r[0] for r in without_wall(ext / "evals.csv")]
    assert ckpt.latest_checkpoint(run)[0] == TOTAL + 2 * EVAL
