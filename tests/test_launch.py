"""One launch path: the step a plan chose is the step the trainer restores, and the
trainer reads each member's checkpoint of that step once, choosing nothing again."""

from __future__ import annotations

import json
import os
import socket
from dataclasses import replace

import pytest

from ctoprl.cli import main
from ctoprl.cli import train as cli_train
from ctoprl.config import ConfigError, TrainConfig
from ctoprl.runs import api, packing
from ctoprl.runs.api import train_group
from ctoprl.runs.packing import Disposition, make_jobs
from ctoprl.runs.resume import plan_runs
from ctoprl.runs.workers import run_job
from ctoprl.storage import checkpoints as ckpt
from ctoprl.sweep import build_grid
from ctoprl.sweep.plan import Resources, make_plan
from ctoprl.training.trainer import Trainer
from ctoprl.variants import variant_name
from tests.test_sweep import grid_spec, parse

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
    real = ckpt.load_weights_only
    monkeypatch.setattr(ckpt, "load_weights_only", lambda path, *a, **k: reads.append(
        f"{path.parent.parent.name}/{path.name}") or real(path, *a, **k))
    capsys.readouterr()
    results = run_job(jobs[0], progress=False)
    # a's newest, 90, is not read: 60 was planned; each file of step 60 is read once
    chunks = [f"replay_{a}-{b}.pt" for a, b in ((0, 30), (30, 60))]
    assert reads == ["a/step_60.pt", "b/step_60.pt"] + [f"{d}/{c}" for d in "ab" for c in chunks]
    assert "falling back" not in capsys.readouterr().err  # nothing chosen again
    assert [r["state"] for r in results] == ["finished", "finished"]
    status = json.loads((dirs[0] / "status.json").read_text())
    assert status["env_step"] == 120


GRID_OPTIONS = ["--env", "Pendulum-v1", "--total-steps", "60", "--no-compile", "--threads",
                "1", "--gamma", "0.95", "--grid", "spsa_schedule=ewma,spall",
                "--grid", "spsa_lr=0.05,0.1", "--grid", "tau=0.01"]


def test_train_and_sweep_expand_a_grid_identically(tmp_path, monkeypatch) -> None:
    """One expansion of algorithms x --grid x seeds (ctoprl.runs.request): the same
    resolved configs from `train` and from `sweep`; td3, which reads no spsa option, is
    one variant in both, and the axis of one value is an option of every run."""
    planned = []
    monkeypatch.setattr(cli_train, "_train",
                        lambda canonical, *a, **k: planned.append(canonical) or 0)
    assert main(["train", "--algo", "td3,ctop", "--seeds", "0-1", *GRID_OPTIONS,
                 "--out", str(tmp_path / "t"), "--processes", "1"]) == 0
    trained = [c for job in planned[0] for c in job.configs]
    grid = build_grid(grid_spec(parse(["--algos", "td3,ctop", "--seeds", "0-1",
                                       *GRID_OPTIONS, "--out", str(tmp_path / "s")])))
    assert sorted(trained, key=repr) == sorted(grid.configs, key=repr)
    assert [variant_name(c) for c in grid.configs[::2]] == ["td3"] + [
        f"ctop-spsa_lr={lr}-spsa_schedule={s}" for s in ("ewma", "spall") for lr in (0.05, 0.1)]
    assert {(c.gamma, c.tau) for c in trained} == {(0.95, 0.01)}
    assert [c.seed for c in grid.configs] == [0, 1] * 5


@pytest.mark.parametrize("cores,processes", [(2, None), (4, None), (3, 2), (1, None), (4, 1)])
def test_train_and_sweep_lay_out_stacks_threads_and_workers_alike(
        tmp_path, monkeypatch, cores, processes) -> None:
    """One rule for the stacks, their threads and the workers at once (on CPU): `train`'s
    on this machine's cores and the local sweep's plan on the same number."""
    monkeypatch.setattr(packing.os, "cpu_count", lambda: cores)
    planned = []
    monkeypatch.setattr(cli_train, "_train", lambda canonical, jobs, runs, procs, *a, **k:
                        planned.append((canonical, procs)) or 0)
    argv = ["--env", "Pendulum-v1", "--total-steps", "60", "--no-compile"]
    more = ["--processes", str(processes)] if processes else []
    assert main(["train", "--algo", "td3,ctop", "--seeds", "0-2", *argv,
                 "--out", str(tmp_path / "t"), *more]) == 0
    (canonical, procs), = planned
    grid = build_grid(grid_spec(parse(["--algos", "td3,ctop", "--seeds", "0-2", *argv,
                                       "--out", str(tmp_path / "t")])))
    plan = make_plan(grid, Resources("local", cores), processes)
    assert [j.run_dirs for j in canonical] == [j.run_dirs for j in plan.jobs]
    assert {j.threads for j in canonical} == {j.threads for j in plan.jobs} == {plan.threads}
    assert min(procs, len(canonical)) == plan.workers
    expected = {(2, None): (4, 2, 1), (4, None): (6, 4, 1), (3, 2): (4, 2, 1),
                (1, None): (2, 1, 1), (4, 1): (2, 1, 4)}[(cores, processes)]
    assert (len(canonical), plan.workers, plan.threads) == expected


def test_the_api_resume_goes_through_the_planner(tmp_path, monkeypatch) -> None:
    """train(..., resume=True) plans as `train --resume` does: a live run is refused in
    the planner's words, a finished one is left as it is (its result read back, nothing
    read or written), and an interrupted stack goes on from the step plan_runs chose."""
    configs = [TrainConfig(algo=a, seed=s, **TINY) for a, s in (("ctop", 0), ("top-td3", 1))]
    dirs = [tmp_path / "a", tmp_path / "b"]
    train_group(configs, dirs, progress=False, tensorboard=False, write_plots=False)
    quiet = dict(progress=False, tensorboard=False, write_plots=False)

    status = json.loads((dirs[0] / "status.json").read_text())
    live = {k: v for k, v in status.items() if k != "pid_start"}  # the parent, alive
    live.update(state="running", pid=os.getppid(), host=socket.gethostname())
    (dirs[0] / "status.json").write_text(json.dumps(live))
    with pytest.raises(ConfigError, match=f"being trained by process {os.getppid()}; stop it"):
        api.train(configs[0], dirs[0], resume=True, **quiet)
    (dirs[0] / "status.json").write_text(json.dumps(status))

    reads = []
    real = ckpt.load_weights_only
    monkeypatch.setattr(ckpt, "load_weights_only", lambda path, *a, **k: reads.append(
        f"{path.parent.parent.name}/{path.name}") or real(path, *a, **k))
    before = {p: p.stat().st_mtime_ns for d in dirs for p in d.rglob("*")}
    results = train_group(configs, dirs, resume=True, **quiet)  # done: skipped
    assert [(r["run_dir"], r["state"]) for r in results] == [(str(d), "finished") for d in dirs]
    assert {p: p.stat().st_mtime_ns for d in dirs for p in d.rglob("*")} == before
    assert reads == []

    damaged = ckpt.checkpoint_path(dirs[1], 90)  # b's newest: the stack's common step is 60
    damaged.write_bytes(damaged.read_bytes()[:100])
    for d in dirs:
        (d / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    longer = [replace(c, total_steps=120) for c in configs]
    planned = plan_runs(make_jobs([c.resolved() for c in longer], dirs, 1))[1]
    assert [(j.disposition, j.step) for j in planned] == [(Disposition.RESUME, 60)]
    restored = []
    monkeypatch.setattr(Trainer, "restore", lambda self, step, snaps, real=Trainer.restore:
                        restored.append(step) or real(self, step, snaps))
    results = api.train_group(longer, dirs, resume=True, **quiet)
    assert restored == [60] and [r["state"] for r in results] == ["finished", "finished"]
    assert json.loads((dirs[1] / "status.json").read_text())["env_step"] == 120


def test_a_fresh_api_run_is_planned_and_refused_by_trains_own_rule(tmp_path, monkeypatch,
                                                                   capsys) -> None:
    """train_group(fresh) goes through plan_runs(fresh=True), as `ctoprl train` does: a
    folder holding a run is refused in one line by the planner before anything is read or
    written (one rule, storage.runfolder.check_new_run_dir); --overwrite redoes it."""
    configs = [TrainConfig(algo=a, seed=s, **TINY) for a, s in (("ctop", 0), ("top-td3", 1))]
    dirs = [tmp_path / "a", tmp_path / "b"]
    planned = []
    real_plan, real_check = api.plan_runs, api.check_runs
    monkeypatch.setattr(api, "plan_runs", lambda *a, **k: planned.append(k) or
                        real_plan(*a, **k))
    monkeypatch.setattr(api, "check_runs", lambda c, **k: planned.append(("checked", len(c)))
                        or real_check(c, **k))
    quiet = dict(progress=False, tensorboard=False, write_plots=False)
    train_group(configs, dirs, **quiet)
    # the request's checks (W&B, bf16, the env), as the CLI's, then the one planner
    assert planned == [("checked", 2), {"overwrite": False, "fresh": True}]
    before = {p: p.stat().st_mtime_ns for d in dirs for p in d.rglob("*")}
    with pytest.raises(ConfigError, match=r"'.*b' already holds a run; pass --overwrite"):
        train_group([configs[0], replace(configs[1], seed=5)], [tmp_path / "c", dirs[1]],
                    **quiet)
    assert not (tmp_path / "c").exists()  # nothing of the other member written
    assert {p: p.stat().st_mtime_ns for d in dirs for p in d.rglob("*")} == before
    # the command line's words for the same folder are the same rule's
    with pytest.raises(ConfigError, match=r"'.*a' already holds a run; pass --overwrite"):
        cli_train.plan_runs(make_jobs([configs[0].resolved()], [dirs[0]], 1), fresh=True)
    results = train_group(configs, dirs, overwrite=True, **quiet)
    assert [r["state"] for r in results] == ["finished", "finished"]
    with pytest.raises(ConfigError, match="must share env, shapes and schedule"):
        train_group([configs[0], TrainConfig(algo="td3", seed=2, **TINY)],
                    [tmp_path / "d", tmp_path / "e"], **quiet)
    assert not (tmp_path / "d").exists()
