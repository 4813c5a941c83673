"""The training loop end to end (SPEC sections 1, 3, 4, 5 and 7) on tiny budgets."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from ctoprl.config import TrainConfig
from ctoprl.hardware import bf16_native, cpu_info
from ctoprl.runs.api import train, train_group
from ctoprl.trained.saved import load_model
from ctoprl.training.seeding import agent_seeds
from ctoprl.training.trainer import Trainer
from tests.helpers import COMPILED_TD3, evaluate_saved

EPISODE_LEN = 5
BF16_EMULATED = (f"bf16 matmuls are emulated on this CPU ({cpu_info().lacks()}): ~45x "
                 "slower than f32, and training in bf16 is refused here")


class CountingEnv(gym.Env):
    """obs = (step within the episode, episodes begun by this instance); fixed-length episodes.

    ``terminate=True``: the episode ends by termination at step 5. ``terminate=False``: it
    never terminates; the TimeLimit wrapper of its registration truncates it at step 5.
    Reward -a^2 (so returns vary with the actions). Actions live in [-2, 2].
    """

    def __init__(self, terminate: bool = True, dtype=np.float32):
        self.terminate, self.dtype = terminate, dtype
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), dtype)
        self.action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.t = 0
        self.episodes = 0

    def _obs(self) -> np.ndarray:
        return np.array([self.t, self.episodes], dtype=self.dtype)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.episodes += 1
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        reward = -float(np.square(action).sum())
        terminated = self.terminate and self.t >= EPISODE_LEN
        return self._obs(), reward, terminated, False, {}


TERM_ID, TRUNC_ID = "CtoprlTestTerminating-v0", "CtoprlTestTruncating-v0"
F64_ID = "CtoprlTestFloat64-v0"  # float64 observations, as MuJoCo's
if F64_ID not in gym.registry:
    gym.register(F64_ID, entry_point=lambda: CountingEnv(dtype=np.float64))
if TERM_ID not in gym.registry:
    gym.register(TERM_ID, entry_point=lambda: CountingEnv(terminate=True))
if TRUNC_ID not in gym.registry:
    gym.register(TRUNC_ID, entry_point=lambda: CountingEnv(terminate=False),
                 max_episode_steps=EPISODE_LEN)

# threads=1: tiny networks gain nothing from a second thread, and on a busy 2-core machine
# two threads per process were measured ~10x slower than one.
TINY = dict(actor_hidden="16,16", critic_hidden="16,16", batch_size=8, eval_episodes=1,
            compile=False, n_quantiles=5, threads=1)


@pytest.fixture(autouse=True)
def one_thread():
    """A Trainer used directly does not set the thread count; train() sets it from the
    config. Restore the process's count afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def run_trainer(config: TrainConfig, run_dir: Path) -> Trainer:
    trainer = Trainer.fresh([config], [run_dir], progress=False, tensorboard=False)
    trainer.run()
    return trainer


# --------------------------------------------------------------------------- (a) term/trunc
@pytest.mark.parametrize("env_id,terminates", [(TERM_ID, True), (TRUNC_ID, False)])
def test_terminated_vs_truncated_in_replay(tmp_path, env_id, terminates):
    total = 23
    config = TrainConfig(algo="td3", env=env_id, total_steps=total, random_steps=total,
                         learning_starts=10, eval_every=1000, **TINY)
    trainer = run_trainer(config, tmp_path / "run")
    r = trainer.stack.replay
    assert r.size == total
    obs = r.data["obs"][0, :total].numpy()
    next_obs = r.data["next_obs"][0, :total].numpy()
    term = r.data["terminated"][0, :total].numpy()
    # Episodes of 5 steps back to back: step k (0-based) is the (k % 5 + 1)-th of its episode.
    steps = np.arange(total)
    np.testing.assert_array_equal(obs[:, 0], steps % EPISODE_LEN)
    np.testing.assert_array_equal(next_obs[:, 0], steps % EPISODE_LEN + 1)
    ends = (steps % EPISODE_LEN) == EPISODE_LEN - 1
    assert ends.sum() == 4
    # At an episode's end the stored next_obs is the final obs (t = 5, same episode), not the
    # reset obs (t = 0, next episode) ...
    np.testing.assert_array_equal(next_obs[ends, 0], EPISODE_LEN)
    np.testing.assert_array_equal(next_obs[:, 1], obs[:, 1])
    # ... and the next transition starts from the reset obs of a new episode.
    np.testing.assert_array_equal(obs[1:, 1] - obs[:-1, 1], ends[:-1].astype(np.float32))
    if terminates:
        np.testing.assert_array_equal(term, ends.astype(np.float32))
    else:  # truncation is stored as not terminated: its target bootstraps
        np.testing.assert_array_equal(term, np.zeros(total, dtype=np.float32))
    _, episodes = read_csv(tmp_path / "run" / "episodes.csv")
    assert [int(row["length"]) for row in episodes] == [EPISODE_LEN] * 4
    assert [int(row["env_step"]) for row in episodes] == [5, 10, 15, 20]


# --------------------------------------------------------------------------- (b) warm-up
def test_algorithm_warmup_defaults():
    td3 = TrainConfig(algo="td3").resolved()
    assert (td3.random_steps, td3.learning_starts) == (25_000, 25_000)
    assert (td3.actor_hidden, td3.critic_hidden) == ("256,256", "256,256")
    for algo in ("top-td3", "ctop"):
        c = TrainConfig(algo=algo).resolved()
        assert (c.random_steps, c.learning_starts) == (25_000, 1_000)
        assert (c.actor_hidden, c.critic_hidden) == ("256,256,256", "256,256,256")
    c = TrainConfig(algo="ctop").resolved()
    assert c.spsa_decay == pytest.approx(0.9)
    # explicit values are kept
    c = TrainConfig(algo="td3", random_steps=7, learning_starts=300, batch_size=8).resolved()
    assert (c.random_steps, c.learning_starts) == (7, 300)


@pytest.mark.parametrize("random_steps,learning_starts", [(15, 10), (8, 12)])
def test_random_steps_and_learning_starts(tmp_path, random_steps, learning_starts):
    total, seed = 40, 3
    config = TrainConfig(algo="ctop", env=TERM_ID, total_steps=total, seed=seed,
                         random_steps=random_steps, learning_starts=learning_starts,
                         eval_every=1000, **TINY)
    trainer = Trainer.fresh([config], [tmp_path / "run"], progress=False, tensorboard=False)
    act_calls, update_sizes, from_update = [], [], []
    stack = trainer.stack
    act_fn, update_fn, actions = stack.act_fn, stack.update_fn, trainer._actions

    def spy_act(actor, obs):
        act_calls.append((trainer.env_step, obs.dim()))
        return act_fn(actor, obs)

    def spy_update(*args):
        update_sizes.append(trainer.stack.replay.size)
        return update_fn(*args)

    def spy_actions(t):
        if t >= random_steps and trainer.next_action is not None:
            from_update.append(t)  # the last update computed this step's action
        return actions(t)

    stack.act_fn, stack.update_fn, trainer._actions = spy_act, spy_update, spy_actions
    trainer.run()
    # first update once learning_starts transitions are stored, then one per env step
    assert update_sizes[0] == learning_starts
    assert update_sizes == list(range(learning_starts, total + 1))
    assert trainer.stack.n_updates == total - learning_starts + 1
    # the actor acts (obs [n, obs_dim]) from env step random_steps on, never before;
    # evaluation calls (obs [n, episodes, obs_dim]) are the only others
    # ... from act_fn where the previous step had no update, else from that update
    acting = [step for step, dim in act_calls if dim == 2]
    assert acting == [t for t in range(random_steps, total) if t < learning_starts]
    assert from_update == [t for t in range(random_steps, total) if t >= learning_starts]
    assert all(dim == 3 for step, dim in act_calls if dim != 2)
    # warm-up actions are the uniform draws of the agent's exploration stream
    rng = np.random.default_rng(agent_seeds(seed)["explore"])
    expected = np.stack([rng.uniform(-1.0, 1.0, 1) for _ in range(random_steps)])
    stored = trainer.stack.replay.data["action"][0, :random_steps].numpy()
    np.testing.assert_allclose(stored, expected.astype(np.float32), rtol=0, atol=0)


def test_no_warmup_on_float64_observations(tmp_path):
    config = TrainConfig(algo="td3", env=F64_ID, total_steps=20, random_steps=0,
                         learning_starts=8, eval_every=1000, **TINY)
    run_trainer(config, tmp_path / "run")
    assert json.loads((tmp_path / "run" / "status.json").read_text())["state"] == "finished"


# --------------------------------------------------------------------------- (c) determinism
def _tiny_run(out: Path, seed: int, algo: str = "ctop") -> Path:
    config = TrainConfig(algo=algo, env="Pendulum-v1", seed=seed, total_steps=300,
                         random_steps=100, learning_starts=64, eval_every=150,
                         log_every=100, **TINY)
    train(config, out, progress=False, tensorboard=False, write_plots=False)
    return out


def _without(path: Path, column: str) -> list[list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    k = rows[0].index(column)
    return [r[:k] + r[k + 1:] for r in rows]


def test_same_seed_same_logs_other_seed_differs(tmp_path):
    a = _tiny_run(tmp_path / "a", seed=1)
    b = _tiny_run(tmp_path / "b", seed=1)
    c = _tiny_run(tmp_path / "c", seed=2)
    assert (a / "episodes.csv").read_bytes() == (b / "episodes.csv").read_bytes()
    # evals.csv and train.csv differ only in their wall-clock columns (wall_s, steps_per_s)
    assert _without(a / "evals.csv", "wall_s") == _without(b / "evals.csv", "wall_s")
    assert _without(a / "train.csv", "steps_per_s") == _without(b / "train.csv", "steps_per_s")
    assert len(_without(a / "evals.csv", "wall_s")) == 3  # header + evals at 150 and 300
    da = load_model(a / "final_model.pt").stacks
    db = load_model(b / "final_model.pt").stacks
    for key in ("actor", "critic", "critic_target"):
        assert torch.equal(da[key], db[key])
    assert (a / "episodes.csv").read_bytes() != (c / "episodes.csv").read_bytes()
    assert _without(a / "evals.csv", "wall_s") != _without(c / "evals.csv", "wall_s")


# --------------------------------------------------------------------------- (d) run folder
EPISODE_BASE = ["episode", "env_step", "return", "length"]
EXTRA = {"td3": [], "top-td3": ["beta", "arm", "p_0", "p_1"],
         "ctop": ["beta", "beta_bar", "delta", "feedback_norm", "grad"]}


@pytest.mark.parametrize("algo", ["td3", "top-td3", "ctop"])
def test_run_folder_contents(tmp_path, algo):
    out = tmp_path / algo
    config = TrainConfig(algo=algo, env="Pendulum-v1", seed=4, total_steps=250,
                         random_steps=50, learning_starts=50, eval_every=125, log_every=100,
                         **TINY)
    result = train(config, out, progress=False, tensorboard=True, write_plots=False)
    assert result["state"] == "finished" and math.isfinite(result["final_eval"])

    meta = json.loads((out / "config.json").read_text())
    resolved = meta["config"]
    assert resolved["algo"] == algo and resolved["seed"] == 4
    assert resolved["random_steps"] == 50 and resolved["learning_starts"] == 50
    assert resolved["spsa_decay"] == pytest.approx(0.9)  # filled in by resolved()
    assert set(resolved) == set(TrainConfig().to_dict())
    for pkg in ("torch", "gymnasium", "mujoco", "ctoprl"):
        assert meta["versions"][pkg]
    assert meta["versions"]["torch"] == torch.__version__
    assert meta["versions"]["gymnasium"] == gym.__version__
    assert "git_revision" in meta
    assert meta["command"] == sys.argv  # the command line of the process that trained it

    cols, evals = read_csv(out / "evals.csv")
    assert cols == ["env_step", "return_mean", "return_std", "episodes", "wall_s"]
    assert [int(r["env_step"]) for r in evals] == [125, 250]
    assert all(int(r["episodes"]) == 1 and float(r["return_std"]) == 0.0 for r in evals)
    assert float(evals[-1]["return_mean"]) == pytest.approx(result["final_eval"])

    cols, episodes = read_csv(out / "episodes.csv")
    assert cols == EPISODE_BASE + EXTRA[algo] + ["q_bias"]  # q_bias: every learner's (8.4)
    assert [int(r["env_step"]) for r in episodes] == [200]  # Pendulum: 200-step episodes
    assert int(episodes[0]["length"]) == 200

    cols, train_rows = read_csv(out / "train.csv")
    assert cols == ["env_step", "critic_loss", "actor_loss", "q_mean", "steps_per_s"]
    assert [int(r["env_step"]) for r in train_rows] == [100, 200]
    assert all(math.isfinite(float(r["critic_loss"])) for r in train_rows)

    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())
    saved = load_model(out / "final_model.pt")
    spec = saved.spec
    assert spec.kind == ("td3" if algo == "td3" else "top")
    assert spec.actor_hidden == (16, 16) and spec.obs_dim == 3 and spec.act_dim == 1
    actor = spec.actor_layout.unflatten(saved.stacks["actor"])
    critic = spec.critic_layout.unflatten(saved.stacks["critic"])
    assert actor[0].shape == (1, 3, 16) and critic[0].shape == (2, 4, 16)
    mean, std, returns = evaluate_saved(out, episodes=2, seed=0)
    # Pendulum rewards lie in [-16.27, 0]: 200 steps score in [-3255, 0]
    assert math.isfinite(mean) and len(returns) == 2 and -3300 < mean <= 0
    assert json.loads((out / "status.json").read_text())["state"] == "finished"


# --------------------------------------------------------------------------- (e) beta log
@pytest.mark.parametrize("algo", ["top-td3", "ctop"])
def test_episode_beta_column(tmp_path, algo):
    config = TrainConfig(algo=algo, env=TERM_ID, seed=5, total_steps=120, random_steps=60,
                         learning_starts=20, eval_every=1000, **TINY)
    run_trainer(config, tmp_path / "run")
    _, rows = read_csv(tmp_path / "run" / "episodes.csv")
    assert len(rows) == 120 // EPISODE_LEN
    betas = [float(r["beta"]) for r in rows]
    if algo == "ctop":
        for r in rows:  # c = 1: beta = beta_bar + delta, |delta| <= 1
            assert float(r["beta"]) == pytest.approx(float(r["beta_bar"]) + float(r["delta"]),
                                                     abs=1e-12)
            assert abs(float(r["delta"])) <= 1.0
            assert float(r["grad"]) == pytest.approx(
                float(r["feedback_norm"]) * float(r["delta"]), abs=1e-12)
        assert len(set(betas)) == len(betas)  # a fresh Delta every episode
        # beta_bar moves by the SPSA step: beta_bar_2 = beta_bar_1 + 0.1 g_1 (rho_1 = 1)
        assert float(rows[1]["beta_bar"]) == pytest.approx(
            float(rows[0]["beta_bar"]) + 0.1 * float(rows[0]["grad"]), abs=1e-12)
    else:
        arms = [-1.0, 0.0]
        for r in rows:
            assert float(r["beta"]) == arms[int(r["arm"])]
            assert float(r["p_0"]) + float(r["p_1"]) == pytest.approx(1.0)
        assert float(rows[0]["p_0"]) == 0.5  # log-weights start at 0


# --------------------------------------------------------------------------- (f) learning
# Budget measured on a busy 2-core machine (single-threaded, compiled update): 10k steps take
# ~12-30 s per algorithm once compiled, plus ~20-35 s for each of the two update graphs
# (TD3; TOP, shared by top-td3 and ctop) on a cold inductor cache; eager TOP updates were
# ~3x slower. lr 1e-3 and gamma 0.98 (rl-zoo's Pendulum settings) instead of the SPEC's
# 3e-4 / 0.99, which need far more steps. Final evaluations over seeds 0-3 at 10k steps:
# td3 -128/-231/-148/-197, top-td3 -125/-227/-150/-197, ctop -123/-220/-149/-198.
# LEARN_STEPS: how long each learns. Evaluations every 1k steps of seeds 0-3, each family
# trained as one stack (a member equals its solo run bit for bit), at 7k, 8k, 9k, 10k:
# td3 seed 0 -426 -81 -162 -79, 1 -463 -185 -104 -180, 2 -176 -123 -122 -122, 3 -544 -203
# -171 -155: every seed clears -400 from 8k on, so TD3 learns 8k steps (7k updates, 22%
# fewer); with its actor's gradient sign flipped (measured once, eager, not kept) its run
# scores -1607 -1645 -1651 -1720 -1777 at 1.6k ... 8k. cTOP seed 3: -256 -843 -563 -153
# (it clears -400 at 10k, not at 8k), so TOP-TD3 + cTOP keep 10k.
LEARN_STEPS = {"td3": 8000, "top-td3+ctop": 10_000}
# The networks, batch and rates are COMPILED_TD3 (tests/helpers.py): the compiled tests'
# one configuration, whose update graphs the suite compiles once.
LEARN = dict(COMPILED_TD3, eval_every=2000, eval_episodes=5, threads=1, random_steps=1000,
             learning_starts=1000)


@pytest.mark.slow
@pytest.mark.parametrize("algos", [("td3",), ("top-td3", "ctop")], ids="+".join)
def test_learns_pendulum(tmp_path, algos):
    """TOP-TD3 and cTOP learn as one stack (one process, one 2-agent update graph: a
    member of a stack equals its solo run bit for bit, tests/test_groups.py), TD3 alone."""
    steps = LEARN_STEPS["+".join(algos)]
    configs = [TrainConfig(algo=a, seed=0, total_steps=steps,
                           **{**LEARN, "eval_every": steps // 5}) for a in algos]
    results = train_group(configs, [tmp_path / a for a in algos], progress=False,
                          tensorboard=False, write_plots=False)
    for algo, result in zip(algos, results):
        assert result["state"] == "finished"
        _, evals = read_csv(tmp_path / algo / "evals.csv")
        scores = [float(r["return_mean"]) for r in evals]
        assert len(scores) == 5
        # A random (or untrained) policy scores about -1200 to -1500 on Pendulum; a learned
        # swing-up about -150. Pendulum learning can dip for one evaluation, so the best of
        # the last two evaluations (at 4/5 and all of the steps: 8k and 10k for TOP-TD3 and
        # cTOP, 6.4k and 8k for TD3) must clear -400.
        # At 2k steps (1k updates; TD3: 1.6k, 600): not learned yet.
        assert scores[0] < -600, (algo, scores)
        assert max(scores[-2:]) > -400, (algo, scores)


@pytest.mark.slow
@pytest.mark.skipif(not bf16_native("cpu"), reason=BF16_EMULATED)
def test_bf16_learns_like_f32(tmp_path):
    """Three cTOP seeds, trained as one stack, in f32 and in bf16 reach the same band."""
    finals = {}
    for precision in ("f32", "bf16"):
        configs = [TrainConfig(algo="ctop", seed=s, total_steps=10_000,
                               precision=precision, **LEARN) for s in (0, 1, 2)]
        dirs = [tmp_path / precision / str(s) for s in (0, 1, 2)]
        train_group(configs, dirs, progress=False, tensorboard=False)
        finals[precision] = []
        for d in dirs:
            _, evals = read_csv(d / "evals.csv")
            finals[precision].append(max(float(r["return_mean"]) for r in evals[-2:]))
    for precision, scores in finals.items():
        assert all(s > -400 for s in scores), (precision, finals)
    print("final scores", finals)
    mean_f32, mean_bf16 = (sum(finals[p]) / 3 for p in ("f32", "bf16"))
    assert abs(mean_bf16 - mean_f32) < 100, finals


def test_configure_torch_sets_flush_to_zero():
    """flush_denormal flushes subnormal floats to zero (here on this thread; worker threads
    copy the mode when torch starts them) and --no-flush-denormal keeps IEEE subnormals."""
    from ctoprl.training.api import configure_torch

    # A subnormal float32 (about 1e-39) built from its bits, and results read as bits, so
    # that no float conversion along the way is itself subject to the mode under test.
    tiny = torch.tensor([0x000AE398], dtype=torch.int32).view(torch.float32)
    threads = torch.get_num_threads()

    def bits(t: torch.Tensor) -> int:
        return int(t.view(torch.int32).item())

    try:
        configure_torch(TrainConfig(flush_denormal=False, threads=1))
        assert bits(tiny * 1.0) == 0x000AE398
        configure_torch(TrainConfig(flush_denormal=True, threads=1))
        assert bits(tiny * 1.0) == 0
    finally:
        configure_torch(TrainConfig(threads=threads))
