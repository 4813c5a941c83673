"""cTOP's SPSA beyond the paper (SPEC 8.0-8.2): Spall's gains and two-sided pairs.

The rules are recomputed by hand from real short runs' episodes.csv: Pendulum cut to
25-step episodes, 50 random steps, so episodes 1 and 2 come before the learning clock
(SPEC 8.0) and episode 3 is iteration k = 0.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ctoprl.algo.spsa import ClockedSPSA, perturbation_m2
from ctoprl.cli import build_parser
from ctoprl.cli.options import config_from_args
from ctoprl.config import NO_BOUND, TrainConfig
from ctoprl.report import figures
from ctoprl.report.load import load_run
from ctoprl.runs import api as runs_api
from ctoprl.runs import resume
from ctoprl.runs.api import train_group
from ctoprl.runs.packing import StackJob
from ctoprl.runs.resume import classify_run
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.files import KILL_AT_ENV
from ctoprl.training.builder import default_stability, make_controller, resolve_at_start
from ctoprl.training.envs import config_episode_limit, make_env
from ctoprl.training.seeding import agent_seeds

from .helpers import (
    assert_same_run,
    copy_run,
    expect_user_error,
    pythonpath_env,
    quiet_train,
)

SHORT = dict(env="Pendulum-v1", env_kwargs='{"max_episode_steps": 25}', algo="ctop",
             total_steps=300, random_steps=50, learning_starts=50, batch_size=8,
             actor_hidden="8", critic_hidden="8", n_quantiles=3, eval_every=300,
             eval_episodes=1, log_every=100, checkpoint_every=75, compile=False, threads=1)
SPALL_2 = dict(SHORT, spsa_schedule="spall", spsa_sides=2, seed=1)  # pairs (3,4), (5,6), ...
ALPHA, GAMMA = 0.602, 0.101  # Spall's exponents


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def saved(run: Path) -> dict:
    return json.loads((run / "config.json").read_text())["config"]


def clip(x: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return min(max(x, lo), hi)


@pytest.fixture(scope="module")
def two_sided(tmp_path_factory) -> Path:
    """A spall two-sided run, 300 steps: 12 episodes, pairs from episode 3, checkpoints
    every 75 steps (75 and 225 fall between the two episodes of a pair)."""
    run = tmp_path_factory.mktemp("spall2") / "run"
    quiet_train(TrainConfig(**SPALL_2), run)
    return run


def test_spall_gains_and_updates_recomputed_from_episodes_csv(tmp_path):
    """a_k = max(a / (k + 1 + A)^0.602, a_min), a = eta (1 + A)^0.602, c_k = c / (k+1)^0.101,
    bernoulli Delta, g_k = f~_k Delta_k / c_k, beta_bar_{k+1} = clip(beta_bar_k + a_k g_k)."""
    cfg = TrainConfig(**dict(SHORT, total_steps=400, spsa_schedule="spall", spsa_lr=0.1,
                             spsa_lr_min=0.04, spsa_c=0.5))
    quiet_train(cfg, tmp_path / "run")
    conf = saved(tmp_path / "run")
    # A = 0.1 * (400 - 50) / (25 * 1) = 1.4, resolved from the env's 25-step limit
    assert conf["spsa_stability"] == pytest.approx(1.4, rel=1e-12)
    assert (conf["spsa_perturbation"], conf["beta_min"], conf["beta_max"]) == \
        ("bernoulli", -1.0, 1.0)
    assert conf["spsa_decay"] is None
    eps = rows(tmp_path / "run" / "episodes.csv")
    assert len(eps) == 16
    for r in eps[:2]:  # before the clock: beta_bar unperturbed, the section 8 columns empty
        assert r["beta"] == r["beta_bar"] == eps[0]["beta_bar"]
        assert r["delta"] == r["spsa_a"] == r["spsa_c"] == r["grad"] == ""
    counted = eps[2:]
    a = 0.1 * 2.4 ** ALPHA
    hand = {0: (0.1, 0.5), 1: (a / 3.4 ** ALPHA, 0.5 / 2 ** GAMMA),
            10: (0.04, 0.5 / 11 ** GAMMA)}  # a_10 = 0.0372 is floored at a_min
    assert 0.081 < hand[1][0] < 0.082 and a / 12.4 ** ALPHA < 0.04
    for k, (a_k, c_k) in hand.items():
        assert float(counted[k]["spsa_a"]) == pytest.approx(a_k, rel=1e-12)
        assert float(counted[k]["spsa_c"]) == pytest.approx(c_k, rel=1e-12)
    window: list[float] = []
    prev = 0.0
    for k, r in enumerate(counted):
        delta, a_k, c_k = float(r["delta"]), float(r["spsa_a"]), float(r["spsa_c"])
        assert delta in (-1.0, 1.0)
        assert float(r["beta"]) == clip(float(r["beta_bar"]) + c_k * delta)
        ret = float(r["return"])
        window = (window + [ret - prev])[-5:]
        prev = ret
        f = window[-1] - np.mean(window)
        f = 0.0 if len(window) < 2 else f / np.std(window)
        assert float(r["feedback_norm"]) == pytest.approx(f, abs=1e-12)
        assert float(r["grad"]) == pytest.approx(f * delta / c_k, abs=1e-12)
        if k + 1 < len(counted):
            after = clip(float(r["beta_bar"]) + a_k * float(r["grad"]))
            assert float(counted[k + 1]["beta_bar"]) == pytest.approx(after, abs=1e-15)
    assert len({r["beta_bar"] for r in counted}) > 5  # beta_bar really moved


def test_two_sided_pair_gradient_from_its_two_returns(two_sided):
    """d_k = R+ - R-, s_k = sqrt(mean d^2 over the last 5), g_k = (d_k / s_k) Delta_k /
    (2 c_k); beta_bar stays put during the pair and moves by a_k g_k after it."""
    eps = rows(two_sided / "episodes.csv")
    assert [r["pair_sign"] for r in eps[:2]] == ["", ""]
    pairs = [(eps[i], eps[i + 1]) for i in range(2, len(eps), 2)]
    assert len(pairs) == 5
    diffs: list[float] = []
    for k, (first, second) in enumerate(pairs):
        assert first["delta"] == second["delta"] and first["beta_bar"] == second["beta_bar"]
        assert {first["pair_sign"], second["pair_sign"]} == {"1", "-1"}
        assert first["grad"] == first["feedback_norm"] == ""  # filled on the second only
        delta, a_k, c_k = float(first["delta"]), float(first["spsa_a"]), float(first["spsa_c"])
        for r in (first, second):
            sign = int(r["pair_sign"])
            assert float(r["beta"]) == clip(float(r["beta_bar"]) + sign * c_k * delta)
        plus, minus = (first, second) if first["pair_sign"] == "1" else (second, first)
        d = float(plus["return"]) - float(minus["return"])
        diffs = (diffs + [d])[-5:]
        s = math.sqrt(np.mean(np.square(diffs)))
        assert float(second["feedback_norm"]) == pytest.approx(d / s, rel=1e-12)
        g = d / s * delta / (2 * c_k)
        assert float(second["grad"]) == pytest.approx(g, rel=1e-12)
        if k + 1 < len(pairs):
            after = clip(float(first["beta_bar"]) + a_k * g)
            assert float(pairs[k + 1][0]["beta_bar"]) == pytest.approx(after, abs=1e-15)
    signs = [p[0]["pair_sign"] for p in pairs]
    assert len(set(signs)) == 2  # the order is drawn per pair
    # A = 0.1 * (300 - 50) / (25 * 2) = 0.5
    assert saved(two_sided)["spsa_stability"] == pytest.approx(0.5, rel=1e-12)


def test_a_pair_in_progress_is_not_an_update():
    """After the pair's first episode beta_bar has not moved; a pair cut short by the end
    of training is dropped (nothing but the first episode's row)."""
    ctl = ClockedSPSA(sides=2, beta_init=0.25, stability=1.0, rng=np.random.default_rng(0))
    ctl.begin_episode(counted=True)
    row = ctl.end_episode(10.0)
    assert "grad" not in row and ctl.beta_bar == 0.25 and ctl.k == 0
    state = ctl.state_dict()
    other = ClockedSPSA(sides=2, beta_init=0.25, stability=1.0, rng=np.random.default_rng(5))
    other.load_state_dict(json.loads(json.dumps(state)))  # JSON-able, and restores the pair
    for c in (ctl, other):
        beta = c.begin_episode(counted=True)
        assert beta == 0.25 - row["pair_sign"] * row["delta"]  # c_0 = 1, no bounds
        last = c.end_episode(4.0)
    assert last["feedback_norm"] == (1.0 if row["pair_sign"] == 1 else -1.0)
    assert ctl.state_dict() == other.state_dict() and ctl.k == 1


def test_ewma_two_sided_pairs_draws_and_updates_by_hand():
    """ewma with pairs: Delta = clip(N(0,1)) then the first sign, from the generator in that
    order; c fixed; g = (d / s) Delta / (2 c m2), m2 = 0.5161; rho = 1 on the first update."""
    cfg = TrainConfig(algo="ctop", spsa_sides=2, beta_init="0.3", spsa_c=0.5).resolved()
    ctl = make_controller(cfg, np.random.default_rng(3))
    assert isinstance(ctl, ClockedSPSA) and ctl.columns[-1] == "pair_sign"
    assert type(make_controller(replace(cfg, spsa_sides=1), np.random.default_rng(3))
                ).__name__ == "SPSAController"  # the paper's rule is the unchanged class
    draws = np.random.default_rng(3)
    m2 = perturbation_m2("normal", 1.0)
    beta_bar, diffs = 0.3, []
    for k, returns in enumerate([(5.0, 2.0), (1.0, 4.0)]):
        delta = float(np.clip(draws.standard_normal(), -1, 1))
        first = 1 if draws.random() < 0.5 else -1
        rows_ = []
        for sign, ret in zip((first, -first), returns):
            assert ctl.begin_episode(counted=True) == beta_bar + sign * 0.5 * delta
            rows_.append(ctl.end_episode(ret))
        d = (returns[0] - returns[1]) * first
        diffs.append(d)
        g = d / math.sqrt(np.mean(np.square(diffs))) * delta / (2 * 0.5 * m2)
        assert rows_[1]["grad"] == pytest.approx(g, rel=1e-12)
        beta_bar = (1.0 if k == 0 else 0.9) * beta_bar + 0.1 * g
        assert ctl.beta_bar == pytest.approx(beta_bar, rel=1e-12)
        assert "spsa_a" not in rows_[1]  # spall's columns only


def test_clipped_normal_m2_and_old_states_count_every_episode():
    """m2 = E[clip(N(0,1), -1, 1)^2] = 0.5161 (checked by sampling); a state saved before
    the learning clock loads as counted."""
    assert perturbation_m2("bernoulli") == 1.0
    assert perturbation_m2("normal", 1.0) == pytest.approx(0.5161, abs=5e-5)
    z = np.clip(np.random.default_rng(0).standard_normal(2_000_000), -1.5, 1.5)
    assert perturbation_m2("normal", 1.5) == pytest.approx(float(np.mean(z * z)), abs=2e-3)
    ctl = make_controller(TrainConfig(algo="ctop").resolved(), np.random.default_rng(0))
    ctl.begin_episode(counted=False)
    state = ctl.state_dict()
    assert state["counted"] is False
    del state["counted"]
    ctl.load_state_dict(state)
    assert ctl.counted is True


def test_stability_default_from_the_env_step_budget():
    """Hopper-v5 (1000-step episodes), 1M steps, 25k random: K_est = 975, A = 97.5."""
    cfg = TrainConfig(algo="ctop", env="Hopper-v5", spsa_schedule="spall").resolved()
    assert cfg.spsa_stability is None  # resolved where the env is known
    env = make_env("Hopper-v5")
    assert resolve_at_start(cfg, env).spsa_stability == 97.5
    assert resolve_at_start(replace(cfg, spsa_sides=2), env).spsa_stability == 48.75
    given = replace(cfg, spsa_stability=3.0)
    assert resolve_at_start(given, env).spsa_stability == 3.0
    ewma = TrainConfig(algo="ctop", env="Hopper-v5").resolved()
    assert resolve_at_start(ewma, env).spsa_stability is None  # ewma has no A
    env.close()
    assert default_stability(cfg, None) == 97.5  # no time limit: H = 1000


def test_the_planner_resolves_a_and_beta_init_for_a_new_run_once(tmp_path, monkeypatch):
    """Hopper-v5 under spall, 1M steps: the plan's config holds A = 97.5 and beta_init 0
    before any worker starts (what config.json then keeps); the env is made once for the
    two seeds, and not at all for an ewma run or a spall run whose A is given."""
    made = []
    monkeypatch.setattr(resume, "config_episode_limit",
                        lambda c: made.append(c.seed) or config_episode_limit(c))
    spall = [TrainConfig(algo="ctop", env="Hopper-v5", spsa_schedule="spall", seed=s).resolved()
             for s in (0, 1)]
    dirs = [tmp_path / str(s) for s in (0, 1)]
    runs, jobs = resume.plan_runs([StackJob(spall, dirs, 1)])
    assert [(r.config.spsa_stability, r.config.beta_init) for r in runs.values()] == [
        (97.5, "0"), (97.5, "0")]
    assert [c.spsa_stability for c in jobs[0].configs] == [97.5, 97.5] and made == [0]
    others = [TrainConfig(algo="ctop", env="Hopper-v5").resolved(),
              replace(spall[0], spsa_stability=3.0)]
    runs, _ = resume.plan_runs([StackJob([c], [tmp_path / f"o{i}"], 1)
                                for i, c in enumerate(others)])
    assert [r.config.spsa_stability for r in runs.values()] == [None, 3.0] and made == [0]


def test_the_apis_fresh_train_group_resolves_a_before_the_trainer(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(runs_api, "train_stack",
                        lambda configs, dirs, **kw: seen.extend(configs) or [])
    spall = TrainConfig(algo="ctop", env="Hopper-v5", spsa_schedule="spall", threads=1)
    runs_api.train_group([spall], [tmp_path / "run"], progress=False)
    assert [(c.spsa_stability, c.beta_init) for c in seen] == [(97.5, "0")]


def test_an_extended_spall_run_keeps_its_resolved_a(two_sided, tmp_path):
    """300 -> 400 total steps: A stays 0.5 (the budget would now give 0.7), by the API and
    by the sweep's resume decision."""
    run = copy_run(two_sided, tmp_path / "run")
    longer = TrainConfig(**dict(SPALL_2, total_steps=400))
    decision = classify_run(longer.resolved(), run)
    assert decision.disposition == "resume" and decision.config.spsa_stability == 0.5
    runs, _ = resume.plan_runs([StackJob([longer.resolved()], [run], 1)])
    assert runs[run].config.spsa_stability == 0.5
    quiet_train(longer, run, resume=True)
    assert saved(run)["spsa_stability"] == 0.5 and saved(run)["total_steps"] == 400
    eps = rows(run / "episodes.csv")
    assert eps[:12] == rows(two_sided / "episodes.csv")
    k = (len(eps) - 3) // 2  # the iteration of the last full pair
    a = 0.1 * 1.5 ** ALPHA
    assert float(eps[-1]["spsa_a"]) == pytest.approx(a / (k + 1.5) ** ALPHA, rel=1e-12)


def test_beta_min_none_removes_a_bound(tmp_path):
    """spall's default bounds are -1 and 1; "none" removes one, and config.json keeps it."""
    base = dict(algo="ctop", spsa_schedule="spall", beta_init="-1")
    bounded = TrainConfig(**base).resolved()
    args = build_parser().parse_args(["train", "--spsa-schedule", "spall", "--beta-init", "-1",
                                      "--beta-min", "none", "--beta-max", "null"])
    open_below = config_from_args(args).resolved()  # null: unset, the schedule's default
    assert (open_below.beta_min, open_below.beta_max) == (NO_BOUND, 1.0)
    again = TrainConfig.from_dict(json.loads(json.dumps(open_below.to_dict()))).resolved()
    assert again == open_below
    betas = {}
    for name, cfg in (("bounded", bounded), ("none", open_below)):
        ctl = make_controller(replace(cfg, spsa_stability=0.0), np.random.default_rng(0))
        played = []
        for _ in range(6):  # returns of 0: f~ = 0, so g = 0 and beta_bar stays -1
            played.append(ctl.begin_episode(counted=True))
            ctl.end_episode(0.0)
        betas[name] = played
    assert ctl.beta_bar == -1.0
    assert min(betas["bounded"]) == -1.0 and min(betas["none"]) < -1.5  # -1 - c_k
    # the paper's rule: "none" is its default, no bound
    assert TrainConfig(algo="ctop", beta_min=NO_BOUND).resolved().beta_min is None


REFUSED = [
    (["--spsa-perturbation", "bernoulli"], "--spsa-perturbation bernoulli needs"),
    (["--spsa-schedule", "spall", "--spsa-decay", "0.9"], "--spsa-decay is not used"),
    (["--spsa-schedule", "adam"], "--spsa-schedule must be ewma or spall"),
    (["--spsa-sides", "3"], "--spsa-sides must lie in [1, 2]"),
    (["--spsa-schedule", "spall", "--beta-min", "0.5", "--beta-max", "0.2"],
     "--beta-min 0.5 must not exceed --beta-max 0.2"),
]


@pytest.mark.parametrize("extra, words", REFUSED)
def test_refusals_are_one_line_and_write_nothing(tmp_path, capsys, extra, words):
    out = tmp_path / "out"
    expect_user_error(capsys, ["train", "--env", "Pendulum-v1", "--total-steps", "50",
                               "--no-compile", "--no-progress", "--out", str(out), *extra],
                      words)
    assert not out.exists()


def test_a_bad_bound_in_a_config_file_is_refused(tmp_path, capsys):
    options = tmp_path / "o.yaml"
    options.write_text("spsa_schedule: spall\nbeta_min: low\n")
    expect_user_error(capsys, ["train", "--config", str(options), "--out",
                               str(tmp_path / "out")], "beta_min", "'low'")


def test_a_checkpoint_between_the_two_episodes_of_a_pair_resumes_exactly(two_sided, tmp_path):
    """Resumed from step 225 (episode 9, the pair's first, just ended): the same run."""
    run = copy_run(two_sided, tmp_path / "run")
    ckpt.checkpoint_path(run, 300).unlink()
    (run / "status.json").write_text(json.dumps({"state": "interrupted"}))
    state = ckpt.read_checkpoint(ckpt.checkpoint_path(run, 225))["controller"]
    assert state["pair_open"] and state["in_episode"] and state["k"] == 3
    quiet_train(TrainConfig(**SPALL_2), run, resume=True)
    assert_same_run(two_sided, run)


def test_kill_9_between_the_two_episodes_of_a_pair_resumes_exactly(two_sided, tmp_path):
    """A real SIGKILL just after the step-225 checkpoint (the 3rd, the pair's first episode
    just ended): resumed, the run equals the uninterrupted one."""
    run = tmp_path / "run"
    code = ("import json, sys; from pathlib import Path; from ctoprl.config import TrainConfig; "
            "from tests.helpers import quiet_train; "
            "quiet_train(TrainConfig(**json.loads(sys.argv[1])), Path(sys.argv[2]))")
    env = {**pythonpath_env(), KILL_AT_ENV: "checkpoint:3:after"}
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(SPALL_2), str(run)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert [s for s, _ in ckpt.list_checkpoints(run)][0] == 225
    state = ckpt.read_checkpoint(ckpt.checkpoint_path(run, 225))["controller"]
    assert state["pair_open"] and state["in_episode"]
    quiet_train(TrainConfig(**SPALL_2), run, resume=True)
    assert_same_run(two_sided, run)


def test_stacked_ctop_and_spall_two_sided_equal_solo(two_sided, tmp_path):
    """Plain cTOP, spall two-sided cTOP and ctop-bias in one stack: each as when trained
    alone (ctop-bias's own bias rule is checked on a terminating task in test_bias.py)."""
    plain = TrainConfig(**dict(SHORT, seed=0))
    bias = TrainConfig(**dict(SHORT, algo="ctop-bias", seed=2, beta_init="0"))
    quiet_train(plain, tmp_path / "plain")
    quiet_train(bias, tmp_path / "bias")
    train_group([plain, TrainConfig(**SPALL_2), bias],
                [tmp_path / "g0", tmp_path / "g1", tmp_path / "g2"],
                progress=False, tensorboard=False)
    for solo, member in ((tmp_path / "plain", tmp_path / "g0"), (two_sided, tmp_path / "g1"),
                         (tmp_path / "bias", tmp_path / "g2")):
        assert rows(member / "episodes.csv") == rows(solo / "episodes.csv")
        assert rows(member / "evals.csv")[0]["return_mean"] == \
            rows(solo / "evals.csv")[0]["return_mean"]
    header = (tmp_path / "plain" / "episodes.csv").read_text().splitlines()[0]
    # plain cTOP's columns as before, then every learner's q_bias (SPEC 8.4)
    assert header == ("episode,env_step,return,length,beta,beta_bar,delta,feedback_norm,grad,"
                      "q_bias")
    # a run saved before the SPSA variants (config.json without their keys) is the same run
    path = tmp_path / "plain" / "config.json"
    data = json.loads(path.read_text())
    for key in ("spsa_schedule", "spsa_stability", "spsa_lr_min", "spsa_perturbation",
                "spsa_sides"):
        del data["config"][key]
    path.write_text(json.dumps(data))
    decision = classify_run(replace(plain, total_steps=400).resolved(), tmp_path / "plain")
    assert decision.disposition == "resume"
    assert saved(tmp_path / "g1")["spsa_stability"] == 0.5


# --------------------------------------------------------------------------- a neutral start
def test_spall_starts_at_a_neutral_beta_init_one_and_two_sided(tmp_path, capsys):
    """SPEC 8.0: spall's unset beta_init is 0, resolved where the run starts, stored in
    config.json and held until the learning clock starts; no warning for the default."""
    unset = TrainConfig(**dict(SHORT, spsa_schedule="spall")).resolved()
    assert unset.beta_init is None  # left for the run's start, as spall's A
    assert TrainConfig(**SHORT).resolved().beta_init == "uniform(-1,1)"  # section 4 unchanged
    for sides in (1, 2):
        run = tmp_path / f"sides{sides}"
        quiet_train(TrainConfig(**dict(SHORT, spsa_schedule="spall", spsa_sides=sides)), run)
        assert saved(run)["beta_init"] == "0"
        eps = rows(run / "episodes.csv")
        assert [float(r["beta"]) for r in eps[:2]] == [0.0, 0.0]  # warm-up: held at 0
        assert float(eps[2]["beta_bar"]) == 0.0 and float(eps[2]["beta"]) != 0.0
    assert "warning" not in capsys.readouterr().err


def test_a_drawn_beta_init_under_spall_trains_with_one_warning(tmp_path, capsys):
    """An explicit uniform(a,b) still wins under spall: drawn once, held, one warning line."""
    cfg = TrainConfig(**dict(SPALL_2, beta_init="uniform(-1,1)", total_steps=100))
    quiet_train(cfg, tmp_path / "run")
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(err) == 1 and "--beta-init uniform(-1,1)" in err[0] and "SPEC 8.0" in err[0]
    eps = rows(tmp_path / "run" / "episodes.csv")
    # the controller's stream draws beta_bar_1 first
    drawn = np.random.default_rng(agent_seeds(1)["controller"]).uniform(-1.0, 1.0)
    assert float(eps[0]["beta_bar"]) == drawn != 0.0


def test_a_spall_run_begun_with_a_draw_keeps_it_on_resume(two_sided_drawn, tmp_path):
    """A spall run whose config.json holds uniform(-1,1) (as every run begun before the
    neutral default did) is the same run to a config that leaves beta_init unset: the
    sweep's decision and the API's resume keep the run's value, and it goes on exactly."""
    run = copy_run(two_sided_drawn, tmp_path / "run")
    longer = TrainConfig(**dict(SPALL_2, total_steps=400))  # beta_init unset: the default
    decision = classify_run(longer.resolved(), run)
    assert decision.disposition == "resume"
    assert decision.config.beta_init == "uniform(-1,1)"
    quiet_train(longer, run, resume=True)
    assert saved(run)["beta_init"] == "uniform(-1,1)" and saved(run)["total_steps"] == 400
    straight = tmp_path / "straight"  # with the run's A of its 300-step budget
    quiet_train(replace(longer, beta_init="uniform(-1,1)", spsa_stability=0.5), straight)
    assert_same_run(straight, run)


@pytest.fixture(scope="module")
def two_sided_drawn(tmp_path_factory) -> Path:
    """SPALL_2 begun from a uniform(-1,1) draw, as a spall run before SPEC 8.0's default."""
    run = tmp_path_factory.mktemp("drawn") / "run"
    quiet_train(TrainConfig(**dict(SPALL_2, beta_init="uniform(-1,1)")), run)
    return run


def test_the_report_beta_figure_shows_spall_gains_on_a_second_axis(two_sided, tmp_path,
                                                                    monkeypatch):
    """beta_<variant>_<task>.png of a spall run draws spsa_a (a_k) on a log axis beside
    beta_bar, from its first to its last logged value; an ewma run's figure has one axis."""
    drawn = {}
    monkeypatch.setattr(figures, "_save", lambda fig, path: drawn.setdefault(path.name, fig))
    ewma = tmp_path / "ewma"
    quiet_train(TrainConfig(**dict(SHORT, total_steps=150)), ewma)
    for name, run in (("spall", two_sided), ("ewma", ewma)):
        figures.plot_ctop_beta("Pendulum-v1", [load_run(run)], tmp_path / f"{name}.png")
    assert len(drawn["ewma.png"].axes) == 1
    beta_axis, gain_axis = drawn["spall.png"].axes
    assert gain_axis.get_yscale() == "log" and "spsa_a" in gain_axis.get_ylabel()
    logged = [float(r["spsa_a"]) for r in rows(two_sided / "episodes.csv") if r["spsa_a"]]
    (line,) = gain_axis.get_lines()
    assert line.get_ydata()[0] == pytest.approx(logged[0], rel=1e-9)
    assert line.get_ydata()[-1] == pytest.approx(logged[-1], rel=1e-9)
    assert logged[-1] < logged[0]  # the gains decay over the run
