"""The command line (``ctoprl.cli.main``): --help, config files, train/evaluate, a NaN env,
--env-kwargs (its user errors are in test_cli_errors.py)."""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import MISSING, fields
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from ctoprl.cli import build_parser, main
from ctoprl.cli.options import config_from_args
from ctoprl.config import TrainConfig
from ctoprl.training.builder import make_controller
from tests.helpers import PENDULUM_TD3, expect_user_error

pytestmark = pytest.mark.usefixtures("restore_threads")


# --------------------------------------------------------------------------- test envs
class NaNAfterEnv(gym.Env):
    """10-step episodes; the instance's 65th step (over all its episodes) returns NaNs."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    NAN_AT = 65

    def __init__(self):
        self.steps = 0
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0, 1.0], dtype=np.float32), {}

    def step(self, action):
        self.steps += 1
        self.t += 1
        obs = np.array([self.t / 10, 1.0], dtype=np.float32)
        if self.steps >= self.NAN_AT:
            obs[:] = np.nan
        return obs, 1.0, self.t >= 10, False, {}


NAN_ID = "CtoprlTestNaN-v0"
if NAN_ID not in gym.registry:
    gym.register(NAN_ID, entry_point=NaNAfterEnv)


# --------------------------------------------------------------------------- helpers
def read_lines(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()]


# --------------------------------------------------------------------------- --help
def _expected_default(name: str, default) -> list[str]:
    per = {"random_steps": (25000, 25000, 25000), "learning_starts": (25000, 1000, 1000),
           "actor_hidden": ("256,256", "256,256,256", "256,256,256"),
           "critic_hidden": ("256,256", "256,256,256", "256,256,256")}
    if default is None and name in per:  # filled in per algorithm (SPEC sections 2, 3)
        return ["per algorithm"] + [f"{a}: {v}" for a, v in
                                    zip(("td3", "top-td3", "ctop"), per[name])]
    if isinstance(default, str):
        return [f"[default: '{default}']"]
    return [f"[default: {default}]"]


def test_help_lists_every_option_with_its_default(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    squeezed = "".join(text.split())  # help is wrapped at spaces and hyphens
    # split the help into one chunk per option, so that each default is found at its option
    chunks = dict(re.findall(r"(--[a-z0-9-]+)\s+(?:[A-Z]+\s+)?(.*?)(?=\n\s+--|\Z)", text,
                             flags=re.S))
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.metadata.get("cli") is False:  # set by the program (a grid's variant), no option
            assert f"{flag} " not in text, flag
            continue
        assert flag in text, flag
        default = f.default if f.default is not MISSING else None
        shown = f.metadata.get("shown")  # the default in words (--wandb: off)
        for expected in [f"[default: {shown}]"] if shown else _expected_default(f.name, default):
            assert "".join(expected.split()) in squeezed, (flag, expected)
            own = "".join(chunks.get(flag, "").split())
            if not f.type.startswith("bool"):
                assert "".join(expected.split()) in own, (flag, expected, own)
    for literal in ("[default: 1000000]", "[default: 256]", "[default: 0.005]",
                    "[default: 'Hopper-v5']", "[default: 'ctop']", "--no-compile"):
        assert "".join(literal.split()) in squeezed, literal


# --------------------------------------------------------------------------- config files
@pytest.mark.parametrize("suffix", ["yaml", "json"])
def test_config_file_applied_and_overridden(tmp_path, suffix):
    data = {"algo": "ctop", "env": "Pendulum-v1", "total_steps": 60, "random-steps": 30,
            "learning_starts": 30, "batch_size": 8, "actor-hidden": "8", "critic_hidden": "8",
            "n_quantiles": 3, "eval_every": 60, "eval_episodes": 1, "gamma": 0.95,
            "seed": 7, "beta_init": 0.25, "compile": False, "threads": 1}
    path = tmp_path / f"conf.{suffix}"
    if suffix == "json":
        path.write_text(json.dumps(data))
    else:
        path.write_text("".join(f"{k}: {json.dumps(v)}\n" for k, v in data.items()))
    out = tmp_path / "run"
    rc = main(["train", "--out", str(out), "--config", str(path), "--gamma", "0.9",
               "--seed", "11", "--no-progress"])
    assert rc == 0
    config = json.loads((out / "config.json").read_text())["config"]
    # from the file
    assert config["algo"] == "ctop" and config["total_steps"] == 60
    assert config["random_steps"] == 30 and config["learning_starts"] == 30
    assert config["batch_size"] == 8 and config["n_quantiles"] == 3
    assert str(config["actor_hidden"]) == "8" and config["compile"] is False
    assert float(config["beta_init"]) == 0.25
    # overridden on the command line
    assert config["gamma"] == 0.9 and config["seed"] == 11
    # untouched defaults
    assert config["tau"] == 0.005 and config["spsa_lr"] == 0.1
    rows = read_lines(out / "episodes.csv")
    assert rows[0][:5] == ["episode", "env_step", "return", "length", "beta"]


# --------------------------------------------------------------------------- train, evaluate
def test_train_then_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *PENDULUM_TD3, "--algo", "top-td3",
                 "--n-quantiles", "3"]) == 0
    printed = capsys.readouterr().out
    assert "finished" in printed and str(out) in printed
    assert json.loads((out / "status.json").read_text())["state"] == "finished"
    assert main(["evaluate", str(out), "--episodes", "2"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    match = re.search(r"return (-?[\d.]+) ± ([\d.]+) over 2 episode", line)
    assert match, line
    assert math.isfinite(float(match.group(1))) and -3300 < float(match.group(1)) <= 0


def _bandit_probabilities(rows: list[dict], lr: float, decay: float) -> list[list[float]]:
    """Each episode's arm probabilities, recomputed from the logged returns and arms:
    f~ over the last 5 feedbacks (population std), then w_k <- decay w_k and
    w_k <- w_k + lr f~ / max(exp(w_k), 1e-4) for the played arm k."""
    w, window, prev, out = [0.0, 0.0], [], 0.0, []
    for row in rows:
        total = math.exp(w[0]) + math.exp(w[1])
        out.append([math.exp(w[0]) / total, math.exp(w[1]) / total])
        ret = float(row["return"])
        window = (window + [ret - prev])[-5:]
        prev = ret
        mean = sum(window) / len(window)
        std = math.sqrt(sum((x - mean) ** 2 for x in window) / len(window))
        fn = (window[-1] - mean) / std if len(window) > 1 and std > 0 else 0.0
        k = int(row["arm"])
        w[k] *= decay
        w[k] += lr * fn / max(math.exp(w[k]), 1e-4)
    return out


def test_bandit_decay_reaches_the_controller_of_a_run(tmp_path):
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), *PENDULUM_TD3, "--algo", "top-td3", "--n-quantiles", "3",
            "--env-kwargs", '{"max_episode_steps": 25}', "--total-steps", "125",
            "--eval-every", "125", "--bandit-lr", "0.2", "--bandit-decay", "0.5"]
    assert main(argv) == 0
    assert json.loads((out / "config.json").read_text())["config"]["bandit_decay"] == 0.5
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5  # 25-step episodes
    logged = [float(r[f"p_{k}"]) for r in rows for k in (0, 1)]

    def expected(decay: float) -> list[float]:
        return [p for ps in _bandit_probabilities(rows, 0.2, decay) for p in ps]

    assert logged == pytest.approx(expected(0.5), rel=1e-12)
    # the log tells the decays apart: 0.8 (a tie to the lr) or 0.9 would not match it
    for decay in (0.8, 0.9):
        assert logged != pytest.approx(expected(decay), rel=1e-6)


def test_bandit_decay_from_a_config_file(tmp_path):
    path = tmp_path / "conf.yaml"
    path.write_text("algo: top-td3\nbandit_lr: 0.3\nbandit_decay: 0.75\n")
    args = build_parser().parse_args(["train", "--config", str(path), "--bandit-lr", "0.2"])
    config = config_from_args(args).resolved()
    bandit = make_controller(config, np.random.default_rng(0))
    assert (bandit.lr, bandit.decay) == (0.2, 0.75)


def test_evaluate_without_model_is_a_user_error(tmp_path, capsys):
    expect_user_error(capsys, ["evaluate", str(tmp_path)], "final_model.pt")


# --------------------------------------------------------------------------- NaN env
def test_nan_observation_fails_the_run_and_keeps_its_logs(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), "--env", NAN_ID, "--algo", "ctop",
            "--total-steps", "200", "--random-steps", "50", "--learning-starts", "20",
            "--batch-size", "8", "--actor-hidden", "8", "--critic-hidden", "8",
            "--n-quantiles", "3", "--eval-every", "20", "--eval-episodes", "1",
            "--no-compile", "--threads", "1", "--no-progress"]
    rc = main(argv)
    assert rc == 1  # the run failed: not a usage error
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "failed"
    assert "non-finite" in status["message"] and "65" in status["message"]
    assert status["env_step"] in (64, 65)  # the last good step (or the failing one)
    # evaluations at steps 20, 40, 60 and the six 10-step episodes before the NaN are kept
    evals = read_lines(out / "evals.csv")
    assert [r[0] for r in evals[1:]] == ["20", "40", "60"]
    episodes = read_lines(out / "episodes.csv")
    assert [r[1] for r in episodes[1:]] == ["10", "20", "30", "40", "50", "60"]
    assert all(r[2] == "10.0" for r in episodes[1:])
    assert not (out / "final_model.pt").exists()


# ---------------------------------------------------------------------------
# --env-kwargs: keyword arguments of gymnasium.make, for training and evaluation


def test_env_kwargs_reach_training_and_evaluation_envs(tmp_path, capsys):
    from ctoprl.algo.learner import make_act_fn
    from ctoprl.trained.saved import load_model
    from ctoprl.training.envs import ActionScaler, make_env
    from ctoprl.training.evaluation import evaluate_policies
    from ctoprl.training.trainer import Trainer
    from tests.helpers import evaluate_saved

    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *PENDULUM_TD3, "--env-kwargs", '{"g": 2.0}']) == 0
    saved = json.loads((out / "config.json").read_text())["config"]
    assert saved["env_kwargs"] == '{"g": 2.0}'
    # the envs a run trains and evaluates on are built with them
    cfg = TrainConfig.from_dict(saved).resolved()
    trainer = Trainer.fresh([cfg], [tmp_path / "other"], progress=False, tensorboard=False)
    agent = trainer.agents[0]
    assert agent.env.unwrapped.g == 2.0 and [e.unwrapped.g for e in agent.eval_envs] == [2.0]
    # `ctoprl evaluate` plays the saved policy on envs with the run's kwargs
    mean, _, returns = evaluate_saved(out, episodes=2, seed=5)
    model = load_model(out / "final_model.pt")
    spec, actor = model.spec, model.stacks["actor"]

    def play(kwargs):
        envs = [make_env("Pendulum-v1", kwargs) for _ in range(2)]
        return evaluate_policies(make_act_fn(spec), actor, [envs],
                                 [ActionScaler(envs[0].action_space)], [5], 0)[0]

    assert returns == play({"g": 2.0})
    assert returns != play(None)


def test_env_kwargs_from_a_config_file_mapping(tmp_path):
    path = tmp_path / "opts.yaml"
    path.write_text("env: Pendulum-v1\nenv_kwargs:\n  g: 3.5\n")
    parser = build_parser()
    args = parser.parse_args(["train", "--out", str(tmp_path / "o"), "--config", str(path)])
    assert config_from_args(args).resolved().env_kwargs == '{"g": 3.5}'


@pytest.mark.parametrize("text, message", [
    ('{"bogus": 1}', "cannot create env 'Pendulum-v1' with --env-kwargs {\"bogus\": 1}: "),
    ("[1, 2]", "--env-kwargs must be a JSON object, got '[1, 2]'"),
    ("{g: 2}", "--env-kwargs must be a JSON object, got '{g: 2}'"),
])
def test_bad_env_kwargs_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, text, message):
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3, "--env-kwargs", text],
                      message)
    assert not out.exists()
