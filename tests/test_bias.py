"""The critic's bias (SPEC 8.4, q_bias for every learner) and ctop-bias (SPEC 8.3): the math by
hand, the episode-end hook against an independent recomputation from a real run's replay and
networks, beta_bar's update from episodes.csv, resume, stack against solo, the old header
kept, the report's figure.

Runs are tiny: Pendulum cut to 25-step episodes that only truncate, with gamma 0.5 (H_b = 7,
so 18 usable steps per episode), 8-unit networks, eager updates.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from ctoprl import report
from ctoprl.algo.bias import bias_horizon, critic_bias, discounted_returns, usable_steps
from ctoprl.algo.controllers import BiasController
from ctoprl.algo.learner import critic_forward
from ctoprl.config import ConfigError, TrainConfig
from ctoprl.runs.api import train_group
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.logs import RunLogger
from ctoprl.training.bias import EpisodeBias
from ctoprl.training.trainer import Trainer
from tests.helpers import assert_same_model, copy_run, make_grid, quiet_train

EPISODE = 25
SHORT = dict(env="Pendulum-v1", env_kwargs=json.dumps({"max_episode_steps": EPISODE}),
             total_steps=300, random_steps=50, learning_starts=50, gamma=0.5, batch_size=8,
             actor_hidden="8", critic_hidden="8", n_quantiles=3, eval_every=150,
             eval_episodes=1, log_every=100, checkpoint_every=150, compile=False, threads=1)


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- the math by hand
def test_horizon():
    assert bias_horizon(0.99) == 459  # ceil(ln 0.01 / ln 0.99) = ceil(458.2)
    assert bias_horizon(0.5) == 7  # ceil(6.64)
    assert bias_horizon(1.0) is None and bias_horizon(0.0) == 0


def test_bias_of_a_terminated_episode_by_hand():
    # gamma 1/2, r = 1, 2, 3: G = 1 + 2/2 + 3/4 = 2.75, 2 + 3/2 = 3.5, 3
    assert discounted_returns([1.0, 2.0, 3.0], 0.5).tolist() == [2.75, 3.5, 3.0]
    # terminated: every step counts; Q - G = 1.25, -2.5, 0
    b = critic_bias(np.array([4.0, 1.0, 3.0]), np.array([1.0, 2.0, 3.0]), True, 0.5)
    assert b == pytest.approx(-1.25 / 3, rel=1e-15)
    # the same steps only truncated: 3 steps < H_b = 7 after any of them, U is empty
    assert critic_bias(np.array([4.0, 1.0, 3.0]), np.array([1.0, 2.0, 3.0]), False, 0.5) is None
    # gamma = 1: only a terminated episode counts
    assert critic_bias(np.zeros(600), np.ones(600), False, 1.0) is None
    assert critic_bias(np.zeros(3), np.ones(3), True, 1.0) == pytest.approx(-2.0)


def test_bias_of_a_truncated_episode_keeps_only_steps_h_b_before_the_end():
    # T = 10, gamma 1/2, H_b = 7: usable t with 9 - t >= 7, i.e. t = 0, 1, 2
    assert usable_steps(10, False, 7).tolist() == [True] * 3 + [False] * 7
    # r = 1: G_t = 2 (1 - 2^-(10 - t)) = 2 - 2^-9, 2 - 2^-8, 2 - 2^-7 (exact in binary)
    q = np.array([2.0, 2.0, 2.0] + [100.0] * 7)  # the cut-off steps must not count
    b = critic_bias(q, np.ones(10), False, 0.5)
    assert b == (2 ** -9 + 2 ** -8 + 2 ** -7) / 3  # Q - G = 2 - G_t
    # long episodes: blocks of discounted_returns agree with the recursion
    rng = np.random.default_rng(0)
    r = rng.normal(size=1000)
    g, acc = np.empty(1000), 0.0
    for t in range(999, -1, -1):
        acc = r[t] + 0.99 * acc
        g[t] = acc
    np.testing.assert_allclose(discounted_returns(r, 0.99), g, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- the hook, recomputed
@pytest.mark.parametrize("algo", ["td3", "ctop-bias"])
def test_q_bias_is_the_critics_mean_against_the_returns_observed(tmp_path, algo):
    """The last episode's q_bias, recomputed independently from the trainer's replay (a ring
    of 40 that has wrapped) and final networks: critic by critic, returns step by step."""
    config = TrainConfig(algo=algo, seed=2, buffer_size=40, **SHORT)
    trainer = Trainer.fresh([config], [tmp_path / "run"], progress=False, tensorboard=False)
    trainer.run()
    rows = read_rows(tmp_path / "run" / "episodes.csv")
    assert [r["q_bias"] == "" for r in rows] == [True, True] + [False] * 10  # clock: step 50
    replay, spec = trainer.stack.replay, trainer.stack.spec
    idx = [(replay.ptr - EPISODE + k) % replay.capacity for k in range(EPISODE)]
    obs = replay.data["obs"][0, idx].unsqueeze(0)
    act = replay.data["action"][0, idx].unsqueeze(0)
    q1, q2 = critic_forward(spec, spec.critic_layout.unflatten(trainer.stack.state["critic"]),
                            obs, act)
    q = ((q1 + q2) / 2).mean(dim=-1)[0].double().numpy()
    rewards = replay.data["reward"][0, idx].double().numpy()
    assert not replay.data["terminated"][0, idx].any()  # Pendulum only truncates
    g = [sum(0.5 ** (i - t) * rewards[i] for i in range(t, EPISODE)) for t in range(EPISODE)]
    usable = range(EPISODE - 7)  # T - 1 - t >= H_b = 7
    expected = np.mean([q[t] - g[t] for t in usable])
    assert float(rows[-1]["q_bias"]) == pytest.approx(expected, rel=1e-9)


def test_ctop_bias_moves_beta_bar_against_the_bias(tmp_path):
    """beta_bar recomputed from episodes.csv: S = |b| first, then 0.9 S + 0.1 |b|;
    beta_bar' = clip(beta_bar - bias_lr * b / S, -2, 1); every episode played at beta_bar."""
    config = TrainConfig(algo="ctop-bias", seed=1, bias_lr=0.6, **SHORT)
    assert (config.resolved().beta_min, config.resolved().beta_max) == (-2.0, 1.0)
    quiet_train(config, tmp_path / "run")
    rows = read_rows(tmp_path / "run" / "episodes.csv")
    assert list(rows[0]) == ["episode", "env_step", "return", "length", "beta", "beta_bar",
                             "q_bias"]
    # SPEC 8.0: an episode started before random_steps = 50 leaves beta_bar empty (the
    # first two, of 25 steps), played at beta_init
    warm = [r for r in rows if int(r["env_step"]) - int(r["length"]) < 50]
    assert len(warm) == 2 and all((r["beta_bar"], r["q_bias"], float(r["beta"]))
                                  == ("", "", 0.0) for r in warm)
    rows = rows[len(warm):]
    assert all(r["beta"] == r["beta_bar"] for r in rows)
    beta_bar, scale, clipped = 0.0, None, False  # beta_init 0 by default
    for row in rows:
        assert float(row["beta_bar"]) == beta_bar
        if row["q_bias"] == "":
            continue
        b = float(row["q_bias"])
        scale = abs(b) if scale is None else 0.9 * scale + 0.1 * abs(b)
        step = beta_bar - 0.6 * b / scale
        clipped |= not -2.0 <= step <= 1.0
        beta_bar = min(max(step, -2.0), 1.0)
    assert clipped and scale is not None  # the run reached a bound


def test_ctop_bias_refuses_a_drawn_beta_init():
    with pytest.raises(ConfigError, match="beta-init of ctop-bias must be a number"):
        TrainConfig(algo="ctop-bias", beta_init="uniform(-1,1)").resolved()
    # the other learners keep their defaults
    for algo in ("td3", "top-td3", "ctop"):
        c = TrainConfig(algo=algo).resolved()
        assert (c.beta_init, c.beta_min, c.beta_max) == ("uniform(-1,1)", None, None)


def test_bias_controller_state_round_trips():
    a = BiasController(lr=0.1)
    a.begin_episode()
    a.observe_bias(2.0)
    a.end_episode(0.0)
    a.begin_episode()
    a.observe_bias(-1.0)
    b = BiasController(lr=0.1)
    b.load_state_dict(json.loads(json.dumps(a.state_dict())))
    assert a.end_episode(0.0) == b.end_episode(0.0)
    assert (a.beta_bar, a.scale) == (b.beta_bar, b.scale)
    assert (a.beta_bar, a.scale) == pytest.approx((-0.1 + 0.1 / 1.9, 1.9), rel=1e-15)


# --------------------------------------------------------------------------- resume, stacks
def test_ctop_bias_resumes_identically(tmp_path):
    """Resumed from its checkpoint at step 150 (mid-episode), a ctop-bias run repeats the
    uninterrupted one: the same q_bias and beta_bar, byte for byte."""
    config = TrainConfig(algo="ctop-bias", seed=4, **SHORT)
    ref = tmp_path / "ref"
    quiet_train(config, ref)
    run = copy_run(ref, tmp_path / "run")
    ckpt.checkpoint_path(run, 300).unlink()  # as if killed after the step-150 checkpoint
    (run / "status.json").write_text(json.dumps({"state": "interrupted"}))
    quiet_train(config, run, resume=True)
    assert (run / "episodes.csv").read_bytes() == (ref / "episodes.csv").read_bytes()
    assert len({r["beta_bar"] for r in read_rows(run / "episodes.csv")}) > 5
    assert_same_model(run / "final_model.pt", ref / "final_model.pt")


def test_stacked_agents_equal_solo_ones(tmp_path):
    """ctop-bias and ctop in one stack, and two TD3 agents in another, log the same q_bias
    (every byte of episodes.csv) and end with the same networks as each alone."""
    bias, ctop = (TrainConfig(algo=a, seed=s, **SHORT) for a, s in (("ctop-bias", 0),
                                                                    ("ctop", 1)))
    td3 = [TrainConfig(algo="td3", seed=s, **SHORT) for s in (0, 1)]
    train_group([bias, ctop], [tmp_path / "g0", tmp_path / "g1"], progress=False,
                tensorboard=False)
    train_group(td3, [tmp_path / "t0", tmp_path / "t1"], progress=False, tensorboard=False)
    for config, grouped in ((bias, "g0"), (ctop, "g1"), (td3[1], "t1")):
        solo = tmp_path / f"solo_{grouped}"
        quiet_train(config, solo)
        episodes = (tmp_path / grouped / "episodes.csv").read_bytes()
        assert (solo / "episodes.csv").read_bytes() == episodes
        assert sum(r["q_bias"] != "" for r in read_rows(solo / "episodes.csv")) == 10
        assert_same_model(solo / "final_model.pt", tmp_path / grouped / "final_model.pt")


def test_a_ctop_bias_agent_whose_bias_is_not_finite_fails_alone(tmp_path, monkeypatch):
    """A nan bias for the ctop-bias agent of a stack at its first counted episode fails
    that agent (status failed, one line) as a diverged loss does; its stack-mate trains on
    to the end, every byte of its episodes.csv as alone."""
    bias, ctop = (TrainConfig(algo=a, seed=s, **SHORT) for a, s in (("ctop-bias", 0),
                                                                    ("ctop", 1)))
    quiet_train(ctop, tmp_path / "solo")
    measure = EpisodeBias.__call__

    def poisoned(self, i, length, env_step):
        value = measure(self, i, length, env_step)
        return float("nan") if i == 0 and value is not None else value

    monkeypatch.setattr(EpisodeBias, "__call__", poisoned)
    train_group([bias, ctop], [tmp_path / "g0", tmp_path / "g1"], progress=False,
                tensorboard=False)
    failed, done = (json.loads((tmp_path / g / "status.json").read_text())
                    for g in ("g0", "g1"))
    assert failed["state"] == "failed" and done["state"] == "finished"
    assert failed["message"] == "the critic's bias must be finite, got nan at env step 75"
    assert [r["env_step"] for r in read_rows(tmp_path / "g0" / "episodes.csv")] == ["25", "50"]
    assert ((tmp_path / "g1" / "episodes.csv").read_bytes()
            == (tmp_path / "solo" / "episodes.csv").read_bytes())


# --------------------------------------------------------------------------- old runs, report
def test_a_run_saved_before_q_bias_keeps_its_header(tmp_path):
    """A resume reopens episodes.csv at the checkpoint's offset and writes the columns of
    the header it finds: a run saved before q_bias existed goes on without it."""
    old = "episode,env_step,return,length,beta,beta_bar\r\n1,25,-100.0,25,0.0,0.0\r\n"
    (tmp_path / "episodes.csv").write_text(old, newline="")
    positions = {"episodes": len(old)}
    for name, header in (("evals", "env_step,return_mean\r\n"), ("train", "env_step\r\n")):
        (tmp_path / f"{name}.csv").write_text(header, newline="")
        positions[name] = len(header)
    logger = RunLogger(tmp_path, BiasController.columns, tensorboard=False,
                       positions=positions)
    logger.log_episode({"episode": 2, "env_step": 50, "return": -90.0, "length": 25,
                        "beta": -0.5, "beta_bar": -0.5, "q_bias": 3.25})
    logger.close()
    assert (tmp_path / "episodes.csv").read_bytes().decode() == \
        old + "2,50,-90.0,25,-0.5,-0.5\r\n"
    # a fresh file gets the new header, q_bias last
    fresh = RunLogger(tmp_path / "new", BiasController.columns, tensorboard=False)
    fresh.log_episode({"episode": 1, "env_step": 25, "return": -1.0, "length": 25,
                       "beta": 0.0, "beta_bar": 0.0})
    fresh.close()
    assert (tmp_path / "new" / "episodes.csv").read_text().splitlines() == [
        "episode,env_step,return,length,beta,beta_bar,q_bias", "1,25,-1.0,25,0.0,0.0,"]


def test_report_draws_q_bias_per_algorithm_and_task(tmp_path):
    make_grid(tmp_path, envs=("Hopper-v5", "Pendulum-v1"), seeds=2, episodes=True)
    for path in (tmp_path / "Hopper-v5").rglob("episodes.csv"):  # only Hopper logged q_bias
        rows = list(csv.reader(open(path, newline="")))
        rows = [rows[0] + ["q_bias"]] + [r + ["" if i < 3 else str(5.0 - 0.1 * i)]
                                        for i, r in enumerate(rows[1:])]
        with open(path, "w", newline="") as f:
            csv.writer(f).writerows(rows)
    result = report.write_report([tmp_path], bootstrap_reps=100)
    figure = tmp_path / "q_bias_Hopper-v5.png"
    assert figure in result.paths and figure.read_bytes()[:4] == b"\x89PNG"
    assert figure.stat().st_size > 1000
    assert not (tmp_path / "q_bias_Pendulum-v1.png").exists()  # no run logged one


def test_one_line_when_no_episode_can_give_a_bias(tmp_path, capsys):
    """Pendulum's 25-step episodes never terminate and are shorter than H_b = 459: a
    ctop-bias run says so in one line; for the other learners q_bias is only a diagnostic,
    left empty without a word."""
    config = TrainConfig(algo="ctop-bias", seed=0, **{**SHORT, "gamma": 0.99,
                                                      "total_steps": 50})
    quiet_train(config, tmp_path / "run")
    lines = [x for x in capsys.readouterr().err.splitlines() if "q_bias" in x]
    assert lines == ["ctoprl: q_bias comes only from episodes that terminate here "
                     "(Pendulum-v1's episodes end by 25 steps, not more than H_b = 459 of "
                     "gamma 0.99): an env that never terminates logs none, and ctop-bias's "
                     "beta does not move"]
    assert all(r["q_bias"] == "" for r in read_rows(tmp_path / "run" / "episodes.csv"))
    quiet_train(replace(config, algo="td3"), tmp_path / "td3")
    assert "q_bias" not in capsys.readouterr().err
    assert all(r["q_bias"] == "" for r in read_rows(tmp_path / "td3" / "episodes.csv"))
