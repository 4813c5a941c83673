"""``ctoprl`` user errors: bad input, out-of-range options and config-file values, an
existing run: one line, exit 2, nothing written."""

from __future__ import annotations

import json
from dataclasses import fields

import gymnasium as gym
import numpy as np
import pytest

from ctoprl.cli import main
from ctoprl.config import TrainConfig
from tests.helpers import PENDULUM_TD3, expect_user_error, snapshot

pytestmark = pytest.mark.usefixtures("restore_threads")


# --------------------------------------------------------------------------- test envs
class UnboundedEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(2, dtype=np.float32), 0.0, False, False, {}


UNBOUNDED_ID = "CtoprlTestUnbounded-v0"
if UNBOUNDED_ID not in gym.registry:
    gym.register(UNBOUNDED_ID, entry_point=UnboundedEnv)


# --------------------------------------------------------------------------- user errors
BAD_INPUTS = {
    "unknown env": (["--env", "Hoper-v5"], ["unknown env id 'Hoper-v5'", "Hopper-v5"]),
    "unknown algo": (["--algo", "td4"], ["td4"]),
    "one unknown algo of a list": (["--algo", "td3,dqn"], ["dqn"]),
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
    argv = ["train", "--out", str(out), *PENDULUM_TD3, "--total-steps", "100", *extra]
    expect_user_error(capsys, argv, *fragments)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


# Every numeric option out of its range (issue 9): (options, the whole error message).
OUT_OF_RANGE = [
    (["--actor-lr", "0"], "--actor-lr must be positive, got 0.0"),
    (["--actor-lr", "inf"], "--actor-lr must be a finite number, got inf"),
    (["--critic-lr", "-0.0003"], "--critic-lr must be positive, got -0.0003"),
    (["--algo", "sac", "--alpha-lr", "0"], "--alpha-lr must be positive, got 0.0"),
    (["--spsa-lr", "-1"], "--spsa-lr must be positive, got -1.0"),
    (["--spsa-lr", "0"], "--spsa-lr must be positive, got 0.0"),
    (["--spsa-lr", "nan"], "--spsa-lr must be a finite number, got nan"),
    (["--bias-lr", "0"], "--bias-lr must be positive, got 0.0"),
    (["--algo", "ctop-bias", "--beta-init", "uniform(-1,1)"],
     "--beta-init of ctop-bias must be a number, got 'uniform(-1,1)'"),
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
    (["--spsa-stability", "-1"], "--spsa-stability must be >= 0, got -1.0"),
    (["--spsa-lr-min", "-0.01"], "--spsa-lr-min must be >= 0, got -0.01"),
    (["--spsa-lr-min", "nan"], "--spsa-lr-min must be a finite number, got nan"),
    (["--spsa-sides", "0"], "--spsa-sides must lie in [1, 2], got 0"),
    (["--spsa-sides", "3"], "--spsa-sides must lie in [1, 2], got 3"),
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
    line = expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3, *extra])
    assert line == f"ctoprl: error: {message}"
    assert list(tmp_path.iterdir()) == []


def test_every_numeric_option_has_a_range_in_the_table():
    numeric = [f for f in fields(TrainConfig) if str(f.type).split()[0] in ("int", "float")]
    assert len(numeric) == 37  # the filter finds them all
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
    line = expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3, "--config",
                                      str(path)])
    assert line == f"ctoprl: error: {message}"
    assert sorted(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("suffix", ["yaml", "json"])
def test_unknown_option_in_config_file(tmp_path, capsys, suffix):
    path = tmp_path / f"conf.{suffix}"
    data = {"total_steps": 100, "batch_sise": 8}
    path.write_text(json.dumps(data) if suffix == "json" else
                    "total_steps: 100\nbatch_sise: 8\n")
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3, "--config", str(path)],
                      "batch_sise", str(path))
    assert not out.exists()


def test_wrongly_typed_value_in_config_file(tmp_path, capsys):
    path = tmp_path / "conf.yaml"
    path.write_text('n_quantiles: "many"\n')  # not among PENDULUM_TD3's options
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3, "--config", str(path)],
                      "quantiles")
    assert not out.exists()


def test_missing_config_file(tmp_path, capsys):
    out = tmp_path / "run"
    expect_user_error(capsys, ["train", "--out", str(out), "--config",
                               str(tmp_path / "nope.yaml")], "nope.yaml")
    assert not out.exists()


def test_existing_run_is_refused_and_left_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *PENDULUM_TD3]) == 0
    before = snapshot(out)
    assert "config.json" in before and "final_model.pt" in before
    # same config, and another one: both refused without --overwrite
    expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3], "--overwrite")
    expect_user_error(capsys, ["train", "--out", str(out), *PENDULUM_TD3, "--seed", "3"],
                      "--overwrite")
    assert snapshot(out) == before
    # --overwrite replaces it
    assert main(["train", "--out", str(out), *PENDULUM_TD3, "--seed", "3", "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["seed"] == 3
