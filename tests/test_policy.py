"""Trained policies (issue 11): ``ctoprl.load_policy`` of a final model, a checkpoint and
an export plays what ``ctoprl evaluate`` plays; ``ctoprl export`` writes safetensors, a
config and a model card that load back without any pickle; ``evaluate`` takes any
checkpointed step, a killed run and an export.

Everything starts from one tiny real cTOP run on Hopper-v5 (300 env steps, a checkpoint
and an evaluation every 150), trained through the command line in a subprocess: the
``hopper_run`` fixture of conftest.py (videos of it are test_video.py's).
"""

from __future__ import annotations

import json
import os
import pickle
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import ctoprl
from ctoprl.algo.learner import make_act_fn
from ctoprl.cli import main
from ctoprl.storage import checkpoints as ckpt
from ctoprl.trained import evaluate as evaluation
from ctoprl.trained.saved import load_model
from ctoprl.training.envs import make_env
from ctoprl.training.evaluation import evaluate_policies
from tests.helpers import (
    HOPPER_CTOP_300,
    ROOT,
    evaluate_saved,
    expect_user_error,
    one_error_line,
    play_side_by_side,
    pythonpath_env,
    snapshot,
)


@pytest.fixture
def run(hopper_run, tmp_path) -> Path:
    return Path(shutil.copytree(hopper_run, tmp_path / "run"))


def evals_rows(run_dir: Path) -> list[dict[str, str]]:
    import csv

    with open(run_dir / "evals.csv", newline="") as f:
        return list(csv.DictReader(f))


class Recorder:
    """An env wrapper's log: every observation an env returned and every action it got."""

    def __init__(self, monkeypatch):
        self.envs: list = []
        made = evaluation.make_env

        def make(env_id, *args, **kwargs):
            env = made(env_id, *args, **kwargs)
            env.obs_log, env.action_log = [], []
            reset, step = env.reset, env.step

            def logged_reset(**kw):
                out = reset(**kw)
                env.obs_log.append(np.asarray(out[0], dtype=np.float32))
                return out

            def logged_step(action):
                env.action_log.append(np.array(action))
                out = step(action)
                env.obs_log.append(np.asarray(out[0], dtype=np.float32))
                return out

            env.reset, env.step = logged_reset, logged_step
            self.envs.append(env)
            return env

        monkeypatch.setattr(evaluation, "make_env", make)


# --------------------------------------------------------------------------- load_policy
def test_policy_of_a_final_model_acts_as_evaluate_does(hopper_run, monkeypatch, capsys):
    policy = ctoprl.load_policy(hopper_run)
    assert (policy.env_id, policy.algo, policy.seed, policy.env_step) == (
        "Hopper-v5", "ctop", 3, 300)
    assert (policy.spec.obs_dim, policy.spec.act_dim, policy.spec.actor_hidden) == (11, 3, (8,))
    assert policy.kind == "final model" and policy.source == hopper_run / "final_model.pt"
    assert torch.equal(policy.actor, load_model(hopper_run / "final_model.pt").stacks["actor"])

    recorder = Recorder(monkeypatch)
    capsys.readouterr()
    assert main(["evaluate", str(hopper_run), "--episodes", "3", "--seed", "5"]) == 0
    line = capsys.readouterr().out.strip()
    envs = recorder.envs
    assert len(envs) == 3
    # every step of `ctoprl evaluate`: the batch of the three observations (a finished
    # episode's last one stays in it) -> exactly the actions each env was given
    steps = max(len(env.action_log) for env in envs)
    for t in range(steps):
        batch = np.stack([env.obs_log[min(t, len(env.obs_log) - 1)] for env in envs])
        actions = policy(batch)
        assert actions.shape == (3, 3) and actions.dtype == np.float32
        for j, env in enumerate(envs):
            if t < len(env.action_log):
                np.testing.assert_array_equal(actions[j], env.action_log[t])
    low, high = policy.action_space.low, policy.action_space.high
    assert np.all(actions >= low) and np.all(actions <= high)
    # and evaluating with the policy itself gives evaluate's returns, bit for bit
    returns, lengths = play_side_by_side(policy, 3, seed=5)
    mean, std, expected = evaluate_saved(hopper_run, episodes=3, seed=5)
    assert returns == expected and all(n > 1 for n in lengths)
    assert line == f"{hopper_run}: return {mean:.2f} ± {std:.2f} over 3 episode(s)"


def test_one_observation_is_one_episode_of_evaluate(hopper_run):
    policy = ctoprl.load_policy(hopper_run)
    obs = make_env("Hopper-v5").reset(seed=0)[0]
    single = policy(obs)
    assert single.shape == (3,)
    assert np.array_equal(single, policy(obs.astype(np.float64).tolist()))  # any float input
    returns, _ = play_side_by_side(policy, 1, seed=2)
    assert returns == evaluate_saved(hopper_run, episodes=1, seed=2)[2]
    with pytest.raises(ValueError, match=r"expected an observation \[11\]"):
        policy(np.zeros(5))


def test_policy_of_a_checkpoint_scores_what_the_training_logged(hopper_run, capsys):
    """The checkpoint of step 150 is the actor that training evaluated at step 150: its
    evaluation with the training's seeds (evaluation index 1) reproduces evals.csv."""
    logged = {int(r["env_step"]): r for r in evals_rows(hopper_run)}
    for source, step, index in ((hopper_run, 150, 1), (hopper_run / "checkpoints" /
                                                       "step_150.pt", None, 1),
                                (hopper_run, 300, 2), (hopper_run, None, 2)):
        policy = ctoprl.load_policy(source, step=step)
        envs = [make_env("Hopper-v5") for _ in range(2)]
        returns = evaluate_policies(make_act_fn(policy.spec), policy.actor, [envs],
                                    [policy.scaler], [3], index)[0]
        row = logged[policy.env_step]
        assert repr(float(np.mean(returns))) == row["return_mean"]
        assert repr(float(np.std(returns))) == row["return_std"]
        assert play_side_by_side(policy, 2, seed=3, eval_index=index)[0] == returns
    early = ctoprl.load_policy(hopper_run, step=150)
    assert early.kind == "checkpoint" and early.env_step == 150
    assert not torch.equal(early.actor, ctoprl.load_policy(hopper_run).actor)
    capsys.readouterr()
    assert main(["evaluate", str(hopper_run), "--step", "150", "--episodes", "2"]) == 0
    mean, std, _ = evaluate_saved(hopper_run, episodes=2, step=150)
    assert capsys.readouterr().out.strip() == (
        f"{hopper_run}: return {mean:.2f} ± {std:.2f} over 2 episode(s)")


# --------------------------------------------------------------------------- a killed run
def test_a_killed_run_evaluates_its_newest_checkpoint(tmp_path, capsys):
    out = tmp_path / "killed"
    argv = [a if a != "300" else "200000" for a in HOPPER_CTOP_300] + ["--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "ctoprl", *argv], env=pythonpath_env(),
                            cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while len(ckpt.list_checkpoints(out)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    newest = ckpt.list_checkpoints(out)[0][0]
    assert newest >= 300 and not (out / "final_model.pt").exists()
    assert json.loads((out / "status.json").read_text())["state"] == "running"
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "2"]) == 0
    printed = capsys.readouterr()
    assert printed.err.strip() == (f"ctoprl: note: {str(out)!r} holds no final_model.pt "
                                   "(run state: interrupted); using its newest checkpoint, "
                                   f"step {newest}")
    mean, std, _ = evaluate_saved(out, episodes=2, step=newest)
    assert printed.out.strip() == f"{out}: return {mean:.2f} ± {std:.2f} over 2 episode(s)"
    policy = ctoprl.load_policy(out, warn=lambda message: None)
    assert policy.env_step == newest and policy.kind == "checkpoint"


def test_a_damaged_newest_checkpoint_is_passed_over_a_planted_one_refused(run, tmp_path,
                                                                          capsys):
    (run / "final_model.pt").unlink()
    newest = run / "checkpoints" / "step_300.pt"
    newest.write_bytes(newest.read_bytes()[:500])
    said: list[str] = []
    policy = ctoprl.load_policy(run, warn=said.append)
    assert policy.env_step == 150
    assert said[0].startswith(f"checkpoint {str(newest)!r} is corrupt")
    assert "using its newest checkpoint, step 150" in said[1]

    marker = tmp_path / "pwned"
    data = torch.load(run / "checkpoints" / "step_150.pt", weights_only=True)
    data["extra"] = [RunsCode(marker)]
    torch.save(data, newest)
    with pytest.raises(ckpt.UnsafeFileError, match="could run code"):
        ctoprl.load_policy(run, warn=said.append)
    expect_user_error(capsys, ["evaluate", str(run), "--episodes", "1"],
                      f"checkpoint {str(newest)!r}", "refused")
    assert not marker.exists()


class RunsCode:
    """Unpickling this runs a shell command that creates ``marker``: a crafted file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


# --------------------------------------------------------------------------- bad input
def assert_one_line_errors(cases: dict[str, tuple[list[str], str]], folder: Path,
                           capsys) -> None:
    """Each command: exit 2, one line naming the problem, nothing printed or written."""
    before = snapshot(folder)
    for name, (argv, fragment) in cases.items():
        capsys.readouterr()
        assert main(argv) == 2, name
        captured = capsys.readouterr()
        assert captured.out == "", name
        one_error_line(captured.err, fragment)
        assert snapshot(folder) == before, name


def test_bad_paths_and_steps_to_evaluate_are_one_line_errors(run, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "empty").mkdir()
    assert_one_line_errors({
        "a missing path": (["evaluate", str(tmp_path / "nope")], "does not exist"),
        "a step without checkpoint": (
            ["evaluate", str(run), "--step", "77"],
            f"run {str(run)!r} has no checkpoint of step 77 (its checkpoints: 150, 300)"),
        "--step -1": (["evaluate", str(run), "--step", "-1"], "--step must be >= 0, got -1"),
        "a folder with no model": (["evaluate", str(tmp_path / "empty")],
                                   "holds no final_model.pt, no checkpoint"),
        "another file": (["evaluate", str(tmp_path / "afile")], "is neither a run"),
        "a checkpoint at another step": (
            ["evaluate", str(run / "checkpoints" / "step_150.pt"), "--step", "300"],
            "names another step"),
    }, tmp_path, capsys)


# --------------------------------------------------------------------------- export
def test_export_writes_safetensors_a_config_and_a_model_card(hopper_run, tmp_path, capsys):
    out = tmp_path / "export"
    capsys.readouterr()
    assert main(["export", str(hopper_run), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == (
        f"exported ctop seed 3 on Hopper-v5 at env step 300 (final model) -> {out}")
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "config.json",
                                                     "model.safetensors"]
    tensors = load_file(out / "model.safetensors")  # safetensors alone, no ctoprl
    model = load_model(hopper_run / "final_model.pt")
    spec = model.spec
    for network, key, row in (("actor", "actor", 0), ("critic1", "critic", 0),
                              ("critic2", "critic", 1), ("actor_target", "actor_target", 0),
                              ("critic1_target", "critic_target", 0),
                              ("critic2_target", "critic_target", 1)):
        layout = spec.actor_layout if key.startswith("actor") else spec.critic_layout
        for i, layer in enumerate(layout.unflatten(model.stacks[key])):
            name = f"{network}.{i // 2}.{'weight' if i % 2 == 0 else 'bias'}"
            assert torch.equal(tensors[name], layer[row]), name
    assert len(tensors) == 6 * 4 and tensors["actor.0.weight"].shape == (11, 8)
    from safetensors import safe_open

    with safe_open(str(out / "model.safetensors"), framework="pt") as f:
        meta = f.metadata()
    assert {k: meta[k] for k in ("format", "env", "algo", "seed", "env_step")} == {
        "format": "ctoprl-export-1", "env": "Hopper-v5", "algo": "ctop", "seed": "3",
        "env_step": "300"}

    config = json.loads((out / "config.json").read_text())
    run_meta = json.loads((hopper_run / "config.json").read_text())
    assert config["config"] == run_meta["config"] and config["spec"] == asdict(spec) | {
        "actor_hidden": [8], "critic_hidden": [8]}
    assert config["action_space"] == {"low": [-1.0] * 3, "high": [1.0] * 3,
                                      "dtype": "float32"}
    last = evals_rows(hopper_run)[-1]
    assert config["evaluation"]["return_mean"] == float(last["return_mean"])
    assert config["training"]["command"] == run_meta["command"]
    assert config["versions"]["torch"] == torch.__version__

    card = (out / "README.md").read_text()
    command = "ctoprl " + shlex.join(HOPPER_CTOP_300 + ["--out", str(hopper_run)])
    assert f"```bash\n{command}\n```" in card
    score = f"{float(last['return_mean']):.2f} ± {float(last['return_std']):.2f} over 2"
    for fact in ("| algorithm | `ctop`: cTOP", "| environment | `Hopper-v5` (gymnasium ",
                 "| seed | 3 |", "| env steps | 300 (the final model) |",
                 f"| evaluation | {score} episode(s) at env step 300",
                 f"torch {torch.__version__}", "actor 11-8-3"):
        assert fact in card, fact


def test_an_export_plays_as_its_run_without_any_pickle(hopper_run, tmp_path, monkeypatch):
    out = tmp_path / "export"
    assert main(["export", str(hopper_run), "--out", str(out)]) == 0
    from_run = ctoprl.load_policy(hopper_run)
    expected = evaluate_saved(hopper_run, episodes=3, seed=1)

    def no_pickle(*args, **kwargs):
        raise AssertionError("an export was unpickled")

    monkeypatch.setattr(torch, "load", no_pickle)
    monkeypatch.setattr(pickle, "load", no_pickle)
    monkeypatch.setattr(pickle, "loads", no_pickle)
    policy = ctoprl.load_policy(out)
    assert policy.kind == "export" and policy.env_step == 300
    assert (policy.env_id, policy.algo, policy.seed) == ("Hopper-v5", "ctop", 3)
    assert torch.equal(policy.actor, from_run.actor)
    obs = np.random.default_rng(0).normal(size=(4, 11))
    np.testing.assert_array_equal(policy(obs), from_run(obs))
    assert evaluate_saved(out, episodes=3, seed=1) == expected
    assert play_side_by_side(policy, 3, seed=1)[0] == expected[2]


def test_export_of_a_checkpoint_step(hopper_run, tmp_path, capsys):
    out = tmp_path / "early"
    assert main(["export", str(hopper_run), "--step", "150", "--out", str(out)]) == 0
    card = (out / "README.md").read_text()
    first = evals_rows(hopper_run)[0]
    assert "| env steps | 150 (checkpoint step_150.pt; the run was set to 300) |" in card
    assert (f"{float(first['return_mean']):.2f} ± {float(first['return_std']):.2f} over 2 "
            "episode(s) at env step 150") in card
    policy = ctoprl.load_policy(out)
    assert policy.env_step == 150
    assert torch.equal(policy.actor, ctoprl.load_policy(hopper_run, step=150).actor)
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "2"]) == 0
    mean, std, _ = evaluate_saved(hopper_run, step=150, episodes=2)
    assert capsys.readouterr().out.strip() == (
        f"{out}: return {mean:.2f} ± {std:.2f} over 2 episode(s)")
    # --overwrite replaces an export (and keeps what else the folder holds)
    (out / "notes.txt").write_text("mine")
    assert main(["export", str(hopper_run), "--out", str(out), "--overwrite"]) == 0
    assert ctoprl.load_policy(out).env_step == 300 and (out / "notes.txt").exists()


def test_bad_exports_are_one_line_errors_and_write_nothing(run, tmp_path, capsys):
    export = tmp_path / "export"
    assert main(["export", str(run), "--out", str(export)]) == 0
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("x")
    (tmp_path / "afile").write_text("x")
    (tmp_path / "empty").mkdir()
    new = str(tmp_path / "new")
    assert_one_line_errors({
        "evaluate an export at a step": (["evaluate", str(export), "--step", "150"],
                                         "is an exported model"),
        "no --out": (["export", str(run)], "required: --out"),
        "into a foreign folder": (["export", str(run), "--out", str(tmp_path / "mine"),
                                   "--overwrite"], "is not empty and holds no export"),
        "over an export": (["export", str(run), "--out", str(export)], "pass --overwrite"),
        "into the run itself": (["export", str(run), "--out", str(run), "--overwrite"],
                                "the run folder itself"),
        "into a run": (["export", str(export), "--out", str(run), "--overwrite"],
                       "holds a run"),
        "onto a file": (["export", str(run), "--out", str(tmp_path / "afile")],
                        "is not a folder"),
        "an export": (["export", str(export), "--out", new], "is an export already"),
        "a missing step": (["export", str(run), "--step", "7", "--out", new],
                           "no checkpoint of step 7"),
        "a folder with no model": (["export", str(tmp_path / "empty"), "--out", new],
                                   "holds no final_model.pt"),
    }, tmp_path, capsys)
    assert not (tmp_path / "new").exists()


def test_a_damaged_or_foreign_export_is_named(run, tmp_path, capsys):
    out = tmp_path / "export"
    assert main(["export", str(run), "--out", str(out)]) == 0
    model = out / "model.safetensors"
    good = model.read_bytes()
    marker = tmp_path / "pwned"
    for damage in ("truncated", "a pickle"):
        if damage == "truncated":
            model.write_bytes(good[:-10])
        else:  # a pickle that runs code, renamed: safetensors never unpickles it
            torch.save({"x": RunsCode(marker)}, model)
        capsys.readouterr()
        assert main(["evaluate", str(out)]) == 2
        one_error_line(capsys.readouterr().err, f"model {str(model)!r} is corrupt")
    assert not marker.exists()
    model.write_bytes(good)
    config_path = out / "config.json"
    good_config = config_path.read_text()
    config = json.loads(good_config)
    config["spec"]["actor_hidden"] = [16]
    config_path.write_text(json.dumps(config))
    assert main(["evaluate", str(out)]) == 2
    one_error_line(capsys.readouterr().err, f"model {str(model)!r}: actor does not fit")
    # trained on other action bounds than the env's here: refused before any episode
    config = json.loads(good_config)
    config["action_space"]["high"] = [2.0] * 3
    config_path.write_text(json.dumps(config))
    assert main(["evaluate", str(out)]) == 2
    one_error_line(capsys.readouterr().err, "env 'Hopper-v5' here has 11 observations and "
                   "3 actions in [-1, 1]; the policy was trained on 11 and 3 in [-1, 2]")
