"""SAC, TOP-SAC and cTOP-SAC from the command line to a loaded Policy (SPEC section 9):
train.csv's alpha and entropy, a grid over soft_target and the report of it (q_bias, the
beta and arms figures), stacks of their own family, stack equals solo with the hooks
beside it, resume after SIGKILL and SIGTERM (with env kwargs), evaluate, export, the
refused ctop-bias options, and learning Pendulum-v1. (bf16: test_hardware.py; DMC, video
and a SAC model card: test_dmc.py; W&B: test_wandb.py.)"""

from __future__ import annotations

import csv
import json
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import ctoprl
from ctoprl.algo.controllers import ExpWeightsBandit, NoController
from ctoprl.algo.families import deterministic_act_fn
from ctoprl.algo.sac import SACSpec
from ctoprl.algo.spsa import ClockedSPSA
from ctoprl.cli import main
from ctoprl.config import TrainConfig
from ctoprl.runs.api import train_group
from ctoprl.runs.packing import make_jobs
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.runfolder import read_status
from ctoprl.trained.saved import load_model
from ctoprl.training.builder import learner_spec, make_controller, resolve_at_start
from ctoprl.training.envs import make_env
from ctoprl.training.evaluation import evaluate_policies
from tests.helpers import (
    COMPILED_SAC,
    ForkedCli,
    assert_same_model,
    assert_same_run,
    cli_args,
    expect_user_error,
    kill_after,
    quiet_train,
    rows_after,
    signal_after,
)

# Pendulum-v1 (200-step episodes), 16-unit networks, eager updates, one thread.
PENDULUM_SAC = {"env": "Pendulum-v1", "total_steps": 400, "random_steps": 100,
                "learning_starts": 100, "batch_size": 16, "actor_hidden": "16,16",
                "critic_hidden": "16,16", "n_quantiles": 5, "compile": False,
                "eval_every": 200, "eval_episodes": 2, "log_every": 100, "threads": 1}
SAC_COLUMNS = ["env_step", "critic_loss", "actor_loss", "q_mean", "alpha", "entropy",
               "steps_per_s"]


def rows(path: Path, drop: tuple[str, ...] = ()) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


# --------------------------------------------------------------------------- configs
def test_the_sac_family_has_spec_9s_defaults_specs_and_controllers():
    for algo, kind, hidden, ctl in (("sac", "sac", (256, 256), NoController),
                                    ("top-sac", "top", (256,) * 3, ExpWeightsBandit)):
        config = TrainConfig(algo=algo).resolved()
        assert (config.random_steps, config.learning_starts, config.batch_size, config.tau,
                config.actor_lr, config.critic_lr, config.alpha_lr) == (
            10_000, 10_000, 256, 0.005, 3e-4, 3e-4, 3e-4)
        spec = learner_spec(config, 11, 3)
        assert isinstance(spec, SACSpec) and spec.kind == kind
        assert spec.actor_hidden == spec.critic_hidden == hidden
        assert spec.entropy_target == -3.0 and spec.soft_target
        assert isinstance(make_controller(config, np.random.default_rng(0)), ctl)
    # cTOP-SAC takes section 8's SPSA options: spall's gains and bounds, two sides
    spall = TrainConfig(algo="ctop-sac", spsa_schedule="spall", spsa_sides=2,
                        spsa_stability=5.0).resolved()
    assert (spall.beta_min, spall.beta_max, spall.spsa_perturbation) == (-1.0, 1.0,
                                                                        "bernoulli")
    assert spall.beta_init is None  # SPEC 8.0: resolved where the run starts, to 0
    started = resolve_at_start(spall, None)
    assert started.beta_init == "0" and started.spsa_stability == 5.0
    ctl = make_controller(started, np.random.default_rng(0))
    assert isinstance(ctl, ClockedSPSA) and ctl.beta_bar == 0.0
    hard = learner_spec(TrainConfig(algo="top-sac", soft_target=False).resolved(), 3, 1)
    assert not hard.soft_target


def test_ctop_bias_with_the_sac_options_is_refused_in_one_line(capsys, tmp_path):
    base = ["train", "--algo", "ctop-bias", *cli_args(PENDULUM_SAC), "--out",
            str(tmp_path / "x")]
    for extra in (["--no-soft-target"], ["--alpha-lr", "0.001"]):
        expect_user_error(capsys, [*base, *extra], "ctop-bias is a TD3-family learner",
                          "SPEC 9.3", "--soft-target and --alpha-lr")
    assert not (tmp_path / "x").exists()


def test_a_command_with_both_families_plans_separate_stacks():
    configs = [TrainConfig(algo=a, seed=s, **PENDULUM_SAC).resolved()
               for a in ("td3", "top-td3", "ctop", "sac", "top-sac", "ctop-sac") for s in (0, 1)]
    jobs = make_jobs(configs, [Path(f"/x/{i}") for i in range(len(configs))], processes=1)
    stacks = sorted(sorted(c.algo for c in j.configs) for j in jobs)
    assert stacks == [["ctop", "ctop", "top-td3", "top-td3"],
                      ["ctop-sac", "ctop-sac", "top-sac", "top-sac"], ["sac", "sac"],
                      ["td3", "td3"]]


# --------------------------------------------------------------------------- training
@pytest.mark.slow
def test_train_writes_alpha_and_entropy_for_each_learner_and_the_report_shows_them(
        tmp_path, capsys):
    """The three learners with a grid over soft_target (TOP-SAC's and cTOP-SAC's option;
    SAC does not read it, so it trains once): three stacks, five runs; gamma 0.9, so that
    the 200-step episodes give a q_bias (H_b = 44 steps). Then ``ctoprl report``: a column
    per variant, the curves, a beta figure for cTOP-SAC and arms for TOP-SAC (none for
    SAC), and q_bias."""
    out = tmp_path / "runs"
    assert main(["train", "--algo", "sac,top-sac,ctop-sac", "--seeds", "0", "--processes",
                 "1", *cli_args(PENDULUM_SAC, gamma=0.9), "--grid", "soft_target=true,false",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "[ 3] Pendulum-v1 [ctop-sac-soft_target=false 0 | top-sac-soft_target=false 0]: " \
        "2 agent(s)" in printed
    variants = ["sac"] + [f"{a}-soft_target={v}" for a in ("top-sac", "ctop-sac")
                          for v in ("true", "false")]
    assert sorted(p.name for p in (out / "Pendulum-v1").iterdir()) == sorted(variants)
    for variant in variants:
        run = out / "Pendulum-v1" / variant / "seed_0"
        train_rows = list(csv.reader(open(run / "train.csv")))
        assert train_rows[0] == SAC_COLUMNS
        assert [int(r[0]) for r in train_rows[1:]] == [100, 200, 300, 400]
        alpha = [float(r[4]) for r in train_rows[1:]]
        # the first row is the first update's alpha = exp(0); the temperature then falls,
        # as the policy's entropy (~0.6) is above the target entropy -1 of a 1-D action
        assert alpha[0] == 1.0 and all(a < b for a, b in zip(alpha[1:], alpha))
        assert all(np.isfinite(float(r[5])) for r in train_rows[1:])
        config = json.loads((run / "config.json").read_text())["config"]
        assert config["gamma"] == 0.9
        assert config["soft_target"] is (not variant.endswith("false"))
        model = load_model(run / "final_model.pt")
        assert set(model.stacks) == {"actor", "critic", "critic_target"}
        assert model.stacks["actor"].shape[1] == model.spec.actor_layout.n_params
        assert model.spec.actor_layout.sizes[-1] == 2  # mean and log_std of a 1-D action
        assert model.spec.soft_target is config["soft_target"]
        # q_bias: none in the random steps' episode, a finite one in the counted episode
        episodes = rows(run / "episodes.csv")
        assert episodes[0]["q_bias"] == "" and np.isfinite(float(episodes[1]["q_bias"]))
    header = next(csv.reader(open(out / "Pendulum-v1" / "ctop-sac-soft_target=true" /
                                  "seed_0" / "episodes.csv")))
    assert header[4:6] == ["beta", "beta_bar"] and header[-1] == "q_bias"
    # the report: a column per variant (the paper's learners first, then by name)
    rep = tmp_path / "rep"
    assert main(["report", str(out), "--out", str(rep)]) == 0
    table = (rep / "table.md").read_text().splitlines()
    assert table[2] == ("| Task | cTOP-SAC soft_target=false | cTOP-SAC soft_target=true | "
                        "SAC | TOP-SAC soft_target=false | TOP-SAC soft_target=true |")
    assert table[4].startswith("| Pendulum-v1 | ") and table[4].count("(1, 400)") == 5
    cells = rows(rep / "table.csv")
    assert [r["algo"] for r in cells] == sorted(variants)
    assert all(np.isfinite(float(r["mean"])) and r["steps"] == "400" for r in cells)
    figures = {p.name for p in rep.glob("*.png")}
    assert figures == {"curves_Pendulum-v1.png", "q_bias_Pendulum-v1.png"} | {
        f"{kind}_{a}-soft_target={v}_Pendulum-v1.png" for kind, a in
        (("beta", "ctop-sac"), ("arms", "top-sac")) for v in ("true", "false")}, figures


@pytest.mark.parametrize("algos", [("top-sac", "ctop-sac"), ("sac", "sac")])
def test_a_stacked_agent_equals_its_solo_run_and_hooks_ride_along(algos, tmp_path):
    """TOP-SAC beside cTOP-SAC, and two SAC seeds: the second agent of the stack is its
    solo run, bit for bit (episodes, evaluations, every saved network), while the hooks
    work beside it: the first agent stops at its first evaluation (--stop-at-return below
    any return) and is evaluated no more, the second keeps the model of its best
    evaluation (--save-best), and a callback saves each evaluated agent's networks."""
    configs = [TrainConfig(algo=a, seed=s, **PENDULUM_SAC) for a, s in zip(algos, (0, 1))]
    hooked = [replace(configs[0], stop_at_return=-1e9), replace(configs[1], save_best=True)]
    saved = tmp_path / "saved"
    saved.mkdir()
    results = train_group(hooked, [tmp_path / "g0", tmp_path / "g1"], progress=False,
                          tensorboard=False, callbacks=[
                              lambda e: e.save_model(saved / f"{e.index}_{e.env_step}.pt")])
    quiet_train(hooked[1], tmp_path / "solo")
    assert rows(tmp_path / "g1" / "episodes.csv") == rows(tmp_path / "solo" / "episodes.csv")
    assert rows(tmp_path / "g1" / "evals.csv", ("wall_s",)) == \
        rows(tmp_path / "solo" / "evals.csv", ("wall_s",))
    assert_same_model(tmp_path / "g1" / "final_model.pt", tmp_path / "solo" / "final_model.pt")
    assert rows(tmp_path / "g0" / "episodes.csv") != rows(tmp_path / "g1" / "episodes.csv")
    # the hooks
    assert [r["state"] for r in results] == ["stopped", "finished"]
    status = read_status(tmp_path / "g0")
    assert status["env_step"] == 200 and status["message"].startswith("reached return -")
    assert status["message"].endswith(" >= target -1e+09 at env step 200")
    assert sorted(p.name for p in saved.iterdir()) == ["0_200.pt", "1_200.pt", "1_400.pt"]
    assert_same_model(tmp_path / "g0" / "final_model.pt", saved / "0_200.pt")
    assert_same_model(tmp_path / "g1" / "final_model.pt", saved / "1_400.pt")
    evals = rows(tmp_path / "g1" / "evals.csv")
    best = max(evals, key=lambda r: float(r["return_mean"]))["env_step"]
    assert_same_model(tmp_path / "g1" / "best_model.pt", saved / f"1_{best}.pt")
    assert_same_model(tmp_path / "solo" / "best_model.pt", saved / f"1_{best}.pt")


# 600 steps of 50-step episodes (env kwargs), a checkpoint every 200, one evaluation episode.
RESUME = {**PENDULUM_SAC, "total_steps": 600, "checkpoint_every": 200, "eval_every": 200,
          "eval_episodes": 1, "env_kwargs": json.dumps({"max_episode_steps": 50})}
MEMBERS = [Path("Pendulum-v1") / algo / "seed_4" for algo in ("top-sac", "ctop-sac")]


@pytest.mark.slow
def test_a_stack_resumes_to_the_uninterrupted_run_after_sigkill_and_sigterm(tmp_path,
                                                                           capsys):
    """TOP-SAC + cTOP-SAC as one stack in one process, three times at once: uninterrupted; SIGKILLed
    after its checkpoint of step 200 and an episode past 250; SIGTERMed after an episode
    past 250 (a graceful stop: a checkpoint of the step it reached, exit 143). Each resumed
    with ``train --resume`` is the uninterrupted run (train.csv's alpha and entropy
    included) with the same final networks, bit for bit; the env kwargs' 50-step episodes
    hold throughout. The signalled runs are processes; the uninterrupted one, whose
    process is not under test, trains in this one (``main``, one thread: the same bits)."""
    train_args = ["--algo", "top-sac,ctop-sac", "--seeds", "4", "--processes", "1",
                  *cli_args(RESUME)]

    def launch(out: Path) -> ForkedCli:
        return ForkedCli(["train", "--out", str(out), *train_args])

    ref, killed, termed = tmp_path / "ref", tmp_path / "killed", tmp_path / "termed"
    p_kill, p_term = launch(killed), launch(termed)
    kill_after(p_kill, killed / MEMBERS[1] / "checkpoints" / "step_200.pt",
               killed / MEMBERS[1] / "episodes.csv", 250)
    signal_after(p_term, {termed / m: 250 for m in MEMBERS}, signal.SIGTERM)
    _, err = p_term.communicate(timeout=120)
    assert p_term.returncode == 143, err
    stopped = [read_status(termed / m) for m in MEMBERS]
    step = stopped[0]["env_step"]
    assert 250 < step < 600 and [s["env_step"] for s in stopped] == [step, step]
    assert err.strip().splitlines()[-1] == (f"ctoprl: stopped by SIGTERM at env step {step}; "
                                            f"resume with ctoprl train --resume {termed}")
    assert "Traceback" not in err
    for member, status in zip(MEMBERS, stopped):
        assert status["state"] == "interrupted", status
        assert status["message"] == (f"stopped by SIGTERM at env step {step}; resume with "
                                     f"ctoprl train --resume {termed}")
        assert int(ckpt.read_agent_checkpoint(termed / member, step)["env_step"]) == step
        assert not rows_after(termed / member / "episodes.csv", step)
    assert main(["train", "--out", str(ref), *train_args]) == 0, capsys.readouterr().err
    for run in (killed, termed):
        assert main(["train", "--resume", str(run), "--no-progress"]) == 0, \
            capsys.readouterr().err
        for member in MEMBERS:
            assert_same_run(ref / member, run / member)
            a, b = rows(ref / member / "train.csv"), rows(run / member / "train.csv")
            assert [(r["alpha"], r["entropy"]) for r in a] == [(r["alpha"], r["entropy"])
                                                              for r in b]
            assert_same_model(run / member / "final_model.pt", ref / member / "final_model.pt")
    for member in MEMBERS:
        assert [int(r["length"]) for r in rows(ref / member / "episodes.csv")] == [50] * 12
        saved = json.loads((ref / member / "config.json").read_text())["config"]
        assert json.loads(saved["env_kwargs"]) == {"max_episode_steps": 50}


# --------------------------------------------------------------------------- a trained agent
def test_evaluate_and_export_act_as_the_run_did(tmp_path, capsys):
    run = tmp_path / "run"
    quiet_train(TrainConfig(algo="top-sac", seed=2, **PENDULUM_SAC), run)
    policy = ctoprl.load_policy(run)
    assert isinstance(policy.spec, SACSpec)
    # the final model scores what the training's last evaluation logged (index 2)
    envs = [make_env("Pendulum-v1") for _ in range(2)]
    returns = evaluate_policies(deterministic_act_fn(policy.spec), policy.actor, [envs],
                                [policy.scaler], [2], 2)[0]
    assert repr(float(np.mean(returns))) == rows(run / "evals.csv")[-1]["return_mean"]
    # the deterministic action is tanh(mean), in the env's bounds [-2, 2]
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    layers = policy.spec.actor_layout.unflatten(policy.actor)
    x = torch.as_tensor(obs)
    for i in range(0, len(layers), 2):
        x = x @ layers[i][0] + layers[i + 1][0]
        x = torch.relu(x) if i + 2 < len(layers) else x
    np.testing.assert_allclose(policy(obs), 2.0 * torch.tanh(x[:, :1]).numpy(), rtol=1e-6,
                               atol=1e-6)

    out = tmp_path / "export"
    assert main(["export", str(run), "--out", str(out)]) == 0
    tensors = load_file(out / "model.safetensors")
    assert not any(name.startswith("actor_target") for name in tensors)
    assert tensors["actor.2.weight"].shape == (16, 2)  # the Gaussian head: mean, log_std
    assert len(tensors) == 5 * 3 * 2  # actor, 2 critics, 2 target critics; 3 layers (W, b)
    card = (out / "README.md").read_text()
    assert "tanh-squashed Gaussian" in card and "TOP-SAC (ctoprl SPEC 9.2)" in card
    exported = ctoprl.load_policy(out)
    assert torch.equal(exported.actor, policy.actor)
    np.testing.assert_array_equal(exported(obs), policy(obs))
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "2", "--seed", "2"]) == 0
    assert capsys.readouterr().out.startswith(f"{out}: return ")


# --------------------------------------------------------------------------- learning
# Pendulum-v1 from a random policy's ~-1200 to above -600 in 5,000 env steps (1,000 random),
# with 64-unit networks and lr 1e-3 (rl-zoo's Pendulum rate), compiled: COMPILED_SAC
# (tests/helpers.py), whose graphs the suite compiles once. Measured: SAC -246, TOP-SAC -246,
# cTOP-SAC -353 at step 5,000 (eager, before: -246, -374, -242). Broken on purpose, the test
# fails (issue 25 item 4; measured, not kept): compiled, the temperature's gradient sign
# flipped ends SAC at -1,447, TOP-SAC -1,432, cTOP-SAC -1,430 (no evaluation above -1,105);
# eager, the same break ended them at -1,434, -1,426, -1,427, and the actor loss without its
# entropy term (alpha log pi dropped) at -1,493, -1,499 and -1,426 (none above -1,157).
LEARN = dict(COMPILED_SAC, seed=0, total_steps=5000, random_steps=1000, learning_starts=1000,
             eval_every=1000, eval_episodes=5, threads=1, log_every=1000)
LEARNED = -600.0


@pytest.mark.slow
def test_each_learner_learns_pendulum(tmp_path):
    """SAC alone, then TOP-SAC and cTOP-SAC in one stack: ~45 s on 2 cores with a cold
    inductor cache, ~20 s warm."""
    quiet_train(TrainConfig(algo="sac", **LEARN), tmp_path / "sac")
    train_group([TrainConfig(algo="top-sac", **LEARN), TrainConfig(algo="ctop-sac", **LEARN)],
                [tmp_path / "top-sac", tmp_path / "ctop-sac"], progress=False,
                tensorboard=False)
    for algo in ("sac", "top-sac", "ctop-sac"):
        evals = rows(tmp_path / algo / "evals.csv")
        first, last = float(evals[0]["return_mean"]), float(evals[-1]["return_mean"])
        assert first < -900, (algo, first)  # the untrained policy
        assert last > LEARNED, (algo, [r["return_mean"] for r in evals])


# --------------------------------------------------------------------------- presets
def test_the_sac_preset_and_sac_in_the_dmc_preset(tmp_path, capsys):
    out = tmp_path / "sac"
    assert main(["sweep", "--preset", "sac", "--out", str(out), "--dry-run",
                 "--no-calibrate", "--processes", "2"]) == 0
    text = capsys.readouterr().out
    assert "3 algorithm(s) x 3 env(s) x 5 seed(s) = 45 run(s), 1000000 env steps each" in text
    # per env: SAC's 5 seeds and TOP-SAC + cTOP-SAC's 10 agents, each over 2 workers
    assert "stacks: 12 to run" in text
    assert not out.exists()
    assert main(["sweep", "--preset", "dmc", "--out", str(tmp_path / "dmc"), "--dry-run",
                 "--no-calibrate", "--processes", "1", "--seeds", "0"]) == 0
    text = capsys.readouterr().out
    assert "4 algorithm(s) x 6 env(s) x 1 seed(s) = 24 run(s)" in text
    # per env: TD3, TOP-TD3 + cTOP, SAC
    assert "stacks: 18 to run" in text
