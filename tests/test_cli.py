"""The command line (``ctoprl.cli.main``): user errors, options, config files, train/evaluate."""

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
import torch

from ctoprl.cli import build_parser, main
from ctoprl.cli.options import config_from_args
from ctoprl.config import TrainConfig
from ctoprl.training.builder import make_controller

# A tiny, fast run on Pendulum (200-step episodes): 60 env steps, one eval episode.
TINY = ["--env", "Pendulum-v1", "--algo", "td3", "--total-steps", "60", "--random-steps", "30",
        "--learning-starts", "30", "--batch-size", "8", "--actor-hidden", "8",
        "--critic-hidden", "8", "--eval-every", "60", "--eval-episodes", "1", "--no-compile",
        "--threads", "1", "--no-progress"]


@pytest.fixture(autouse=True)
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


# --------------------------------------------------------------------------- test envs
class UnboundedEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(2, dtype=np.float32), 0.0, False, False, {}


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


UNBOUNDED_ID, NAN_ID = "CtoprlTestUnbounded-v0", "CtoprlTestNaN-v0"
if UNBOUNDED_ID not in gym.registry:
    gym.register(UNBOUNDED_ID, entry_point=UnboundedEnv)
if NAN_ID not in gym.registry:
    gym.register(NAN_ID, entry_point=NaNAfterEnv)


# --------------------------------------------------------------------------- helpers
def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def expect_user_error(capsys, argv: list[str], *fragments: str) -> str:
    """Exit code 2 and one line ``ctoprl: error: ...`` on stderr containing ``fragments``."""
    capsys.readouterr()
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 2, (rc, captured.err)
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("ctoprl: error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def read_lines(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()]


# --------------------------------------------------------------------------- user errors
BAD_INPUTS = {
    "unknown env": (["--env", "Hoper-v5"], ["unknown env id 'Hoper-v5'", "Hopper-v5"]),
    "unknown algo": (["--algo", "td4"], ["td4"]),
    "one unknown algo of a list": (["--algo", "td3,sac"], ["sac"]),
    "discrete actions": (["--env", "CartPole-v1"], ["CartPole-v1", "Discrete"]),
    "unbounded actions": (["--env", UNBOUNDED_ID], ["unbounded"]),
    "zero steps": (["--total-steps", "0"], ["--total-steps"]),
    "negative steps": (["--total-steps", "-5"], ["--total-steps", "-5"]),
    "zero batch": (["--batch-size", "0"], ["--batch-size"]),
    "batch above learning starts": (["--batch-size", "64", "--learning-starts", "32"],
                                    ["--batch-size 64", "--learning-starts 32"]),
}


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, name):
    extra, fragments = BAD_INPUTS[name]
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), *TINY, "--total-steps", "100", *extra]
    expect_user_error(capsys, argv, *fragments)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


# Every numeric option out of its range (issue 9): (options, the whole error message).
OUT_OF_RANGE = [
    (["--actor-lr", "0"], "--actor-lr must be positive, got 0.0"),
    (["--actor-lr", "inf"], "--actor-lr must be a finite number, got inf"),
    (["--critic-lr", "-0.0003"], "--critic-lr must be positive, got -0.0003"),
    (["--spsa-lr", "-1"], "--spsa-lr must be positive, got -1.0"),
    (["--spsa-lr", "0"], "--spsa-lr must be positive, got 0.0"),
    (["--spsa-lr", "nan"], "--spsa-lr must be a finite number, got nan"),
    (["--spsa-lr", "2"], "--spsa-lr 2.0 above 1 needs --spsa-decay: its default 1 - spsa_lr "
                         "would be negative"),
    (["--bandit-lr", "0"], "--bandit-lr must be positive, got 0.0"),
    (["--bandit-lr", "-0.1"], "--bandit-lr must be positive, got -0.1"),
    (["--bandit-decay", "1.1"], "--bandit-decay must lie in [0, 1], got 1.1"),
    (["--bandit-decay", "-0.5"], "--bandit-decay must lie in [0, 1], got -0.5"),
    (["--spsa-decay", "1.5"], "--spsa-decay must lie in [0, 1], got 1.5"),
    (["--spsa-decay", "-0.1"], "--spsa-decay must lie in [0, 1], got -0.1"),
    (["--tau", "0"], "--tau must lie in (0, 1], got 0.0"),
    (["--tau", "1.5"], "--tau must lie in (0, 1], got 1.5"),
    (["--tau", "nan"], "--tau must be a finite number, got nan"),
    (["--gamma", "1.01"], "--gamma must lie in [0, 1], got 1.01"),
    (["--gamma=-inf"], "--gamma must be a finite number, got -inf"),
    (["--policy-delay", "0"], "--policy-delay must be a positive integer, got 0"),
    (["--feedback-window", "0"], "--feedback-window must be a positive integer, got 0"),
    (["--spsa-c", "0"], "--spsa-c must be positive, got 0.0"),
    (["--spsa-delta-clip", "0"], "--spsa-delta-clip must be positive, got 0.0"),
    (["--kappa", "0"], "--kappa must be positive, got 0.0"),
    (["--kappa", "nan"], "--kappa must be a finite number, got nan"),
    (["--sigma-eps", "-0.0001"], "--sigma-eps must be >= 0, got -0.0001"),
    (["--exploration-noise", "-0.1"], "--exploration-noise must be >= 0, got -0.1"),
    (["--target-noise", "-0.2"], "--target-noise must be >= 0, got -0.2"),
    (["--target-noise-clip", "-0.5"], "--target-noise-clip must be >= 0, got -0.5"),
    (["--beta-min", "1", "--beta-max", "0.5"], "--beta-min 1.0 must not exceed --beta-max 0.5"),
    (["--beta-min", "nan"], "--beta-min must be a finite number, got nan"),
    (["--stop-at-return", "inf"], "--stop-at-return must be a finite number, got inf"),
    (["--beta-max", "inf"], "--beta-max must be a finite number, got inf"),
    (["--beta-init", "uniform(-inf,1)"],
     "--beta-init: the bounds must be finite, got 'uniform(-inf,1)'"),
    (["--beta-init", "nan"], "--beta-init must be a finite number, got 'nan'"),
    (["--bandit-arms=-1,inf"], "--bandit-arms must be finite numbers, got '-1,inf'"),
    (["--threads", "-2"], "--threads must be >= 0, got -2"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be a positive integer, got 0"),
    (["--n-quantiles", "0"], "--n-quantiles must be a positive integer, got 0"),
    (["--seed", "-1"], "--seed must be >= 0, got -1"),
    (["--total-steps", "0"], "--total-steps must be a positive integer, got 0"),
    (["--batch-size", "-8"], "--batch-size must be a positive integer, got -8"),
    (["--random-steps", "-1"], "--random-steps must be >= 0, got -1"),
    (["--learning-starts", "-8"], "--learning-starts must be >= 0, got -8"),
    (["--buffer-size", "0"], "--buffer-size must be a positive integer, got 0"),
    (["--eval-every", "0"], "--eval-every must be a positive integer, got 0"),
    (["--eval-episodes", "0"], "--eval-episodes must be a positive integer, got 0"),
    (["--log-every", "-1"], "--log-every must be a positive integer, got -1"),
    (["--processes", "0"], "--processes must be at least 1, got 0"),
    (["--processes", "-3"], "--processes must be at least 1, got -3"),
]


@pytest.mark.parametrize("extra, message", OUT_OF_RANGE, ids=[" ".join(e) for e, _ in OUT_OF_RANGE])
def test_out_of_range_option_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, extra,
                                                                   message):
    out = tmp_path / "run"
    line = expect_user_error(capsys, ["train", "--out", str(out), *TINY, *extra])
    assert line == f"ctoprl: error: {message}"
    assert list(tmp_path.iterdir()) == []


def test_every_numeric_option_has_a_range_in_the_table():
    numeric = [f for f in fields(TrainConfig) if str(f.type).split()[0] in ("int", "float")]
    assert len(numeric) == 32  # the filter finds them all
    tested = {a.split("=")[0] for extra, _ in OUT_OF_RANGE for a in extra if a.startswith("--")}
    for f in numeric:
        assert "range" in f.metadata, f.name  # what TrainConfig.validate checks
        assert "--" + f.name.replace("_", "-") in tested, f.name


# The numeric options of the other subcommands (and a config option through `sweep`).
OTHER_COMMANDS = {
    "evaluate --episodes 0": (["evaluate", "{dir}", "--episodes", "0"],
                              "--episodes must be at least 1, got 0"),
    "evaluate --seed -1": (["evaluate", "{dir}", "--seed", "-1"], "--seed must be >= 0, got -1"),
    "sweep --processes 0": (["sweep", "--out", "{dir}", "--processes", "0"],
                            "--processes must be at least 1, got 0"),
    "sweep --gpus-per-job 0": (["sweep", "--out", "{dir}", "--gpus-per-job", "0"],
                               "--gpus-per-job must be positive, got 0.0"),
    "sweep --gpus-per-job nan": (["sweep", "--out", "{dir}", "--gpus-per-job", "nan"],
                                 "--gpus-per-job must be a finite number, got nan"),
    "sweep --tau 2": (["sweep", "--out", "{dir}", "--tau", "2"],
                      "--tau must lie in (0, 1], got 2.0"),
    "sweep --seed -2": (["sweep", "--out", "{dir}", "--seed", "-2"],
                        "--seed must be >= 0, got -2"),
    "report --last-k 0": (["report", "{dir}", "--last-k", "0"],
                          "--last-k must be at least 1, got 0"),
    "report --bootstrap-reps -5": (["report", "{dir}", "--bootstrap-reps", "-5"],
                                   "--bootstrap-reps must be at least 1, got -5"),
    "report --confidence nan": (["report", "{dir}", "--confidence", "nan"],
                                "--confidence must be a finite number, got nan"),
    "report --confidence 1": (["report", "{dir}", "--confidence", "1"],
                              "--confidence must lie in (0, 1), got 1.0"),
    "report --seed -1": (["report", "{dir}", "--seed", "-1"], "--seed must be >= 0, got -1"),
    "report --reference Hopper=0": (["report", "{dir}", "--reference", "Hopper=0"],
                                    "--reference Hopper=0.0: the score must be finite and "
                                    "non-zero"),
    "report --reference Hopper=nan": (["report", "{dir}", "--reference", "Hopper=nan"],
                                      "--reference Hopper=nan: the score must be finite and "
                                      "non-zero"),
}


@pytest.mark.parametrize("name", list(OTHER_COMMANDS))
def test_out_of_range_option_of_other_commands(tmp_path, capsys, name):
    argv, message = OTHER_COMMANDS[name]
    folder = tmp_path / "folder"  # evaluate/report read it, sweep writes into it
    line = expect_user_error(capsys, [a.format(dir=folder) for a in argv])
    assert line == f"ctoprl: error: {message}"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix, key, text, message", [
    ("yaml", "tau", "1.5", "--tau must lie in (0, 1], got 1.5"),
    ("yaml", "spsa_lr", ".nan", "--spsa-lr must be a finite number, got nan"),
    ("yaml", "policy_delay", "0", "--policy-delay must be a positive integer, got 0"),
    ("json", "exploration-noise", "-0.1", "--exploration-noise must be >= 0, got -0.1"),
    ("json", "bandit_decay", "Infinity", "--bandit-decay must be a finite number, got inf"),
])
def test_out_of_range_value_in_config_file(tmp_path, capsys, suffix, key, text, message):
    path = tmp_path / f"conf.{suffix}"
    path.write_text(f'{{"{key}": {text}}}' if suffix == "json" else f"{key}: {text}\n")
    out = tmp_path / "run"
    line = expect_user_error(capsys, ["train", "--out", str(out), *TINY, "--config", str(path)])
    assert line == f"ctoprl: error: {message}"
    assert sorted(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("suffix", ["yaml", "json"])
def test_unknown_option_in_config_file(tmp_path, capsys, suffix):
    path = tmp_path / f"conf.{suffix}"
    data = {"total_steps": 100, "batch_sise": 8}
    path.write_text(json.dumps(data) if suffix == "json" else
                    "total_steps: 100\nbatch_sise: 8\n")
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), *TINY, "--config", str(path)],
                      "batch_sise", str(path))
    assert not out.exists()


def test_wrongly_typed_value_in_config_file(tmp_path, capsys):
    path = tmp_path / "conf.yaml"
    path.write_text('n_quantiles: "many"\n')  # not among TINY's options
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), *TINY, "--config", str(path)],
                      "quantiles")
    assert not out.exists()


def test_missing_config_file(tmp_path, capsys):
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), "--config",
                               str(tmp_path / "nope.yaml")], "nope.yaml")
    assert not out.exists()


def test_existing_run_is_refused_and_left_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *TINY]) == 0
    before = snapshot(out)
    assert "config.json" in before and "final_model.pt" in before
    # same config, and another one: both refused without --overwrite
    expect_user_error(capsys, ["train", "--out", str(out), *TINY], "--overwrite")
    expect_user_error(capsys, ["train", "--out", str(out), *TINY, "--seed", "3"],
                      "--overwrite")
    assert snapshot(out) == before
    # --overwrite replaces it
    assert main(["train", "--out", str(out), *TINY, "--seed", "3", "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["seed"] == 3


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
    assert main(["train", "--out", str(out), *TINY, "--algo", "top-td3",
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
    argv = ["train", "--out", str(out), *TINY, "--algo", "top-td3", "--n-quantiles", "3",
            "--total-steps", "1000", "--eval-every", "1000", "--bandit-lr", "0.2",
            "--bandit-decay", "0.5"]
    assert main(argv) == 0
    assert json.loads((out / "config.json").read_text())["config"]["bandit_decay"] == 0.5
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5  # 200-step episodes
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
    from ctoprl.training.envs import ActionScaler, make_env
    from ctoprl.training.evaluation import evaluate_policies
    from ctoprl.training.models import load_model
    from ctoprl.training.trainer import Trainer
    from tests.helpers import evaluate_saved

    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *TINY, "--env-kwargs", '{"g": 2.0}']) == 0
    saved = json.loads((out / "config.json").read_text())["config"]
    assert saved["env_kwargs"] == '{"g": 2.0}'
    # the envs a run trains and evaluates on are built with them
    cfg = TrainConfig.from_dict(saved).resolved()
    trainer = Trainer.fresh([cfg], [tmp_path / "other"], progress=False, tensorboard=False)
    agent = trainer.agents[0]
    assert agent.env.unwrapped.g == 2.0 and [e.unwrapped.g for e in agent.eval_envs] == [2.0]
    # `ctoprl evaluate` plays the saved policy on envs with the run's kwargs
    mean, _, returns = evaluate_saved(out, episodes=2, seed=5)
    spec, data = load_model(out / "final_model.pt")
    actor = spec.actor_layout.flatten(data["actor"])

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
    expect_user_error(capsys, ["train", "--out", str(out), *TINY, "--env-kwargs", text], message)
    assert not out.exists()
