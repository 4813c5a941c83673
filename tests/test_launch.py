"""One launch path: the step a plan chose is the step the trainer restores, and the
trainer reads each member's checkpoint of that step once, choosing nothing again."""

from __future__ import annotations

import json

from ctoprl.config import TrainConfig
from ctoprl.runs.packing import Disposition, make_jobs
from ctoprl.runs.resume import plan_runs
from ctoprl.runs.workers import run_job
from ctoprl.storage import checkpoints as ckpt
from ctoprl.training import checkpointer
from ctoprl.training.api import train_group

TINY = dict(env="Pendulum-v1", env_kwargs=json.dumps({"max_episode_steps": 20}),
            total_steps=90, random_steps=30, learning_starts=30, batch_size=8,
            actor_hidden="8", critic_hidden="8", n_quantiles=3, eval_every=90,
            eval_episodes=1, log_every=30, checkpoint_every=30, compile=False, threads=1)


def test_the_planned_step_is_the_step_restored_each_checkpoint_read_once(
        tmp_path, monkeypatch, capsys) -> None:
    configs = [TrainConfig(algo=a, seed=s, **TINY) for a, s in (("ctop", 0), ("top-td3", 1))]
    dirs = [tmp_path / "a", tmp_path / "b"]
    train_group(configs, dirs, progress=False, tensorboard=False, write_plots=False)
    assert [s for s, _ in ckpt.list_checkpoints(dirs[0])] == [90, 60]
    damaged = ckpt.checkpoint_path(dirs[1], 90)  # b's newest: its common step is 60
    damaged.write_bytes(damaged.read_bytes()[:100])
    longer = [TrainConfig(**{**c.__dict__, "total_steps": 120}).resolved() for c in configs]
    runs, jobs = plan_runs(make_jobs(longer, dirs, 1))
    assert [(j.disposition, j.step) for j in jobs] == [(Disposition.RESUME, 60)]

    reads = []
    real = checkpointer.read_agent_checkpoint
    monkeypatch.setattr(checkpointer, "read_agent_checkpoint",
                        lambda d, step: reads.append((d.name, step)) or real(d, step))
    capsys.readouterr()
    results = run_job(jobs[0], progress=False)
    assert reads == [("a", 60), ("b", 60)]  # a's newest, 90, is not read: 60 was planned
    assert "falling back" not in capsys.readouterr().err  # nothing chosen again
    assert [r["state"] for r in results] == ["finished", "finished"]
    status = json.loads((dirs[0] / "status.json").read_text())
    assert status["env_step"] == 120
