"""Helpers shared by the test modules: plain functions and the tiny configs the tests
run (fixtures are in conftest.py). A test's numbers live here under the config's name; two
configs that differ stay two configs."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import ctoprl
from ctoprl.cli import main
from ctoprl.config import TrainConfig, learner
from ctoprl.runs.api import train
from ctoprl.runs.workers import worker_context
from ctoprl.storage.runfolder import read_status
from ctoprl.trained.evaluate import evaluate_policy
from ctoprl.trained.saved import load_model
from ctoprl.training.builder import learner_spec
from ctoprl.training.envs import make_env
from ctoprl.training.seeding import eval_seed

ROOT = Path(__file__).resolve().parent.parent  # the checkout whose ctoprl the tests run


# --------------------------------------------------------------------------- tiny configs
# ``ctoprl train`` options. PENDULUM_TD3: a tiny, fast run on Pendulum (200-step episodes):
# 60 env steps, 30 updates, one eval episode (tests/test_cli.py, test_hardware.py).
PENDULUM_TD3 = ["--env", "Pendulum-v1", "--algo", "td3", "--total-steps", "60",
                "--random-steps", "30", "--learning-starts", "30", "--batch-size", "8",
                "--actor-hidden", "8", "--critic-hidden", "8", "--eval-every", "60",
                "--eval-episodes", "1", "--no-compile", "--threads", "1", "--no-progress"]
# The same with a checkpoint at its end (tests/test_hardware.py).
PENDULUM_TD3_CHECKPOINTED = [*PENDULUM_TD3, "--checkpoint-every", "60"]
# TOP-TD3 on Pendulum, 60 env steps, a checkpoint every 30; bandit_lr 0.2 with decay
# 0.8 = 1 - lr: what a run made before bandit_decay existed did (tests/test_loading.py).
PENDULUM_TOP_TD3 = [
    "--env", "Pendulum-v1", "--algo", "top-td3", "--total-steps", "60",
    "--random-steps", "30", "--learning-starts", "30", "--batch-size", "8",
    "--actor-hidden", "8", "--critic-hidden", "8", "--n-quantiles", "3",
    "--eval-every", "60", "--eval-episodes", "1", "--checkpoint-every", "30",
    "--bandit-lr", "0.2", "--bandit-decay", "0.8", "--no-compile", "--threads", "1",
    "--no-progress"]
# Pendulum cut to 25-step episodes: 8 episodes per 200 steps; no --algo, no
# --total-steps (tests/test_wandb.py).
PENDULUM_SHORT_EPISODES = [
    "--env", "Pendulum-v1", "--env-kwargs", '{"max_episode_steps": 25}',
    "--random-steps", "50", "--learning-starts", "50", "--batch-size", "8",
    "--actor-hidden", "8", "--critic-hidden", "8", "--n-quantiles", "3",
    "--eval-every", "100", "--eval-episodes", "1", "--log-every", "50",
    "--checkpoint-every", "100", "--no-compile", "--threads", "1", "--no-progress"]
# One tiny cTOP run on Hopper-v5 (300 env steps, a checkpoint and an evaluation every
# 150), the ``hopper_run`` fixture's (tests/test_policy.py, test_video.py).
HOPPER_CTOP_300 = [
    "train", "--env", "Hopper-v5", "--algo", "ctop", "--seed", "3", "--total-steps",
    "300", "--random-steps", "150", "--learning-starts", "150", "--batch-size", "8",
    "--actor-hidden", "8", "--critic-hidden", "8", "--n-quantiles", "3",
    "--eval-every", "150", "--eval-episodes", "2", "--checkpoint-every", "150",
    "--no-compile", "--threads", "1", "--no-progress"]

# --------------------------------------------------------------------------- compiled tests
# Every compiled test of a family uses one configuration (Pendulum-v1's shapes, 64-unit
# networks, batch 128: the learning tests'), so that a run of the suite compiles each of
# its update graphs (a kind, a number of agents; with or without the actor step) once,
# cold (~10-20 s each on 2 cores); every other test that makes the same graph loads it
# from inductor's cache (TORCHINDUCTOR_CACHE_DIR: ~1-3 s). tests/test_compiled.py's bf16
# graph stays its own.
COMPILED_TD3 = {"env": "Pendulum-v1", "actor_hidden": "64,64", "critic_hidden": "64,64",
                "batch_size": 128, "n_quantiles": 25, "actor_lr": 1e-3, "critic_lr": 1e-3,
                "gamma": 0.98, "compile": True}
COMPILED_SAC = {"env": "Pendulum-v1", "actor_hidden": "64,64", "critic_hidden": "64,64",
                "batch_size": 128, "n_quantiles": 10, "actor_lr": 1e-3, "critic_lr": 1e-3,
                "alpha_lr": 1e-3, "compile": True}
COMPILED_OBS, COMPILED_ACT = 3, 1  # Pendulum-v1's


def random_batch(n: int, seed: int, b: int, obs: int, act: int) -> dict[str, torch.Tensor]:
    """A replay batch of ``n`` agents x ``b`` transitions drawn from ``seed``, with one
    terminal transition per agent (its target must not bootstrap)."""
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(n, b)
    terminated[:, 1] = 1.0
    return {"obs": torch.randn(n, b, obs, generator=g),
            "action": torch.rand(n, b, act, generator=g) * 2 - 1,
            "reward": torch.randn(n, b, generator=g),
            "next_obs": torch.randn(n, b, obs, generator=g),
            "terminated": terminated}


def compiled_spec(algo: str):
    """The update spec a run of ``algo`` under its family's compiled configuration has."""
    options = COMPILED_TD3 if learner(algo).family == "td3" else COMPILED_SAC
    config = TrainConfig(algo=algo, **options).resolved()
    return learner_spec(config, COMPILED_OBS, COMPILED_ACT)


# TrainConfig options. HOPPER_RESUME: Hopper-v5, 600 steps, 8-unit networks, batch 8,
# eager updates, one thread, a checkpoint every 200 (tests/test_checkpoint*.py).
RESUME_TOTAL, RESUME_EVERY, RESUME_EVAL = 600, 200, 100
HOPPER_RESUME = {
    "env": "Hopper-v5", "seed": 3, "total_steps": RESUME_TOTAL, "random_steps": 100,
    "learning_starts": 100, "batch_size": 8, "actor_hidden": "8", "critic_hidden": "8",
    "n_quantiles": 3, "compile": False, "eval_every": RESUME_EVAL, "eval_episodes": 1,
    "log_every": 100, "checkpoint_every": RESUME_EVERY, "threads": 1,
}


# --------------------------------------------------------------------------- processes
def pythonpath_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with this checkout first on
    PYTHONPATH, so that a ``python -m ctoprl`` subprocess runs this checkout's package."""
    env = dict(os.environ if base is None else base)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return env


def ctoprl_cli(*args: str, env: dict | None = None, timeout: float = 300,
               cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """``python -m ctoprl ARGS`` in a fresh process (this checkout's package)."""
    return subprocess.run([sys.executable, "-m", "ctoprl", *args], capture_output=True,
                          text=True, env=pythonpath_env(env), timeout=timeout, cwd=cwd)


class ForkedCli:
    """``ctoprl ARGS`` in a real process of its own session (a process group ``os.killpg``
    reaches), forked from the preloaded forkserver of ctoprl's workers
    (:func:`ctoprl.runs.workers.worker_context`) instead of a fresh interpreter: the same
    ``main(ARGS)`` that ``python -m ctoprl`` runs, its exit status the process's (-9 when
    SIGKILLed), without paying torch's, Gymnasium's and MuJoCo's imports (~3.5 CPU-s) at
    each launch. For tests that launch runs to signal or kill them; a test of what a fresh
    interpreter does (its start, its terminal) launches ``python -m ctoprl``. The API of the
    :class:`subprocess.Popen` it replaces (``pid``, ``poll``, ``communicate``,
    ``returncode``, ``send_signal``); stdout and stderr go to two files of a new folder
    (``logs``, default a temporary one), read back by ``communicate``."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None,
                 logs: Path | None = None) -> None:
        self._logs = Path(tempfile.mkdtemp(prefix="ctoprl-forked-", dir=logs))
        env = pythonpath_env() if env is None else env
        self._process = worker_context().Process(
            target=_forked_main, args=(list(args), dict(env), str(self._logs)))
        self._process.start()
        self.pid = self._process.pid

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        self._process.join(timeout)
        if self._process.exitcode is None:
            raise subprocess.TimeoutExpired(f"ctoprl {self._process.name}", timeout or 0)
        out, err = ((self._logs / name).read_text(errors="replace")  # none: killed before
                    if (self._logs / name).exists() else "" for name in ("out", "err"))
        shutil.rmtree(self._logs, ignore_errors=True)
        return out, err

    def send_signal(self, sig: int) -> None:
        os.kill(self.pid, sig)


def forked_run(*args: str, env: dict[str, str] | None = None, timeout: float = 300
               ) -> subprocess.CompletedProcess:
    """``ctoprl ARGS`` run to its end in a :class:`ForkedCli` process, as ``subprocess.run``
    with ``capture_output`` returns it."""
    proc = ForkedCli(list(args), env)
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(["ctoprl", *args], proc.returncode, out, err)


def _forked_main(args: list[str], env: dict[str, str], logs: str) -> None:
    """The body of a :class:`ForkedCli` process: a session of its own, its environment,
    stdout and stderr into ``logs``/out and ``logs``/err, ``sys.argv`` as ``python -m
    ctoprl ARGS`` has it (a run records its command), then the command; its return value
    the exit status."""
    os.setsid()
    os.environ.clear()
    os.environ.update(env)
    for stream, name in ((sys.stdout, "out"), (sys.stderr, "err")):
        stream.flush()
        fd = os.open(os.path.join(logs, name), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, stream.fileno())
        os.close(fd)
    sys.argv = [str(Path(ctoprl.__file__).with_name("__main__.py")), *args]  # as -m sets it
    code = main(args)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)


def cli_args(options: dict, **changes) -> list[str]:
    """``options`` (TrainConfig fields, with ``changes``) as ``ctoprl train`` options,
    plus ``--no-progress``."""
    opts = {**options, **changes}
    args = []
    for key, value in opts.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + flag[2:])
        else:
            args += [flag, str(value)]
    return args + ["--no-progress"]


# --------------------------------------------------------------------------- errors
def one_error_line(err: str, *fragments: str) -> str:
    """``err`` is one line ``ctoprl: error: ...`` holding every fragment; returns it."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("ctoprl: error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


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


# --------------------------------------------------------------------------- run folders
def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``: relative path -> bytes."""
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def without_wall(path: Path) -> list[list[str]]:
    """evals.csv without its wall-clock column (the one value a rerun cannot repeat)."""
    rows = list(csv.reader(open(path)))
    k = rows[0].index("wall_s")
    return [r[:k] + r[k + 1:] for r in rows]


def assert_same_run(ref: Path, other: Path) -> None:
    """Same evaluations and training episodes byte for byte; same train.csv rows."""
    assert (other / "episodes.csv").read_bytes() == (ref / "episodes.csv").read_bytes()
    assert without_wall(other / "evals.csv") == without_wall(ref / "evals.csv")
    a = list(csv.DictReader(open(ref / "train.csv")))
    b = list(csv.DictReader(open(other / "train.csv")))
    assert [r["env_step"] for r in a] == [r["env_step"] for r in b]
    for key in ("critic_loss", "actor_loss", "q_mean"):  # the loss's own sum rounds freely
        np.testing.assert_allclose([float(r[key]) for r in b], [float(r[key]) for r in a],
                                   rtol=1e-6)
    assert read_status(other)["state"] == "finished"


def assert_same_model(path: Path, ref: Path) -> None:
    """Two saved models equal bit for bit: every network and every value (the pickle's bytes
    may differ, as its memo shares equal strings in one process and not in another)."""
    model, ref_model = load_model(path), load_model(ref)
    assert model.spec == ref_model.spec and model.config == ref_model.config
    assert model.stacks.keys() == ref_model.stacks.keys()
    for key, value in model.stacks.items():
        assert torch.equal(value, ref_model.stacks[key]), key


def evaluate_saved(source: str | Path, episodes: int = 10, seed: int = 0,
                   step: int | None = None, video_dir: str | Path | None = None,
                   ) -> tuple[float, float, list[float]]:
    """``ctoprl evaluate SOURCE`` as a library call: mean, std and returns of the policy
    that :func:`ctoprl.load_policy` loads from ``source`` (a run, a checkpoint, an export)."""
    policy = ctoprl.load_policy(source, step=step)
    return evaluate_policy(policy, episodes, seed, video_dir)


def play_side_by_side(policy, episodes: int, seed: int, eval_index: int = 0):
    """The policy's own episodes, a plain Gymnasium loop calling ``policy(obs_batch)``:
    (returns, lengths). A finished episode's last observation stays in the batch."""
    envs = [make_env(policy.env_id) for _ in range(episodes)]
    obs = np.stack([env.reset(seed=eval_seed(seed, eval_index, j))[0]
                    for j, env in enumerate(envs)]).astype(np.float32)
    returns, lengths, done = [0.0] * episodes, [0] * episodes, [False] * episodes
    while not all(done):
        actions = policy(obs if episodes > 1 else obs[0])
        actions = actions if episodes > 1 else actions[None]
        for j, env in enumerate(envs):
            if done[j]:
                continue
            o, r, term, trunc, _ = env.step(actions[j])
            returns[j] += float(r)
            lengths[j] += 1
            obs[j] = o
            done[j] = term or trunc
    return returns, lengths


# --------------------------------------------------------------------------- resumed runs
# The runs of tests/test_checkpoint*.py: HOPPER_RESUME as a TrainConfig and as a
# ``ctoprl train`` subprocess, killed and signalled.
RESUME_MULTI = ("Hopper-v5/ctop/seed_3", "Hopper-v5/top-td3/seed_3", "Hopper-v5/td3/seed_3")
RESUME_ALGOS = "ctop,top-td3,td3"


def resume_config(algo: str = "ctop", **changes) -> TrainConfig:
    return TrainConfig(algo=algo, **{**HOPPER_RESUME, **changes})


def resume_args(**changes) -> list[str]:
    """HOPPER_RESUME (with ``changes``) as ``ctoprl train`` options."""
    return cli_args(HOPPER_RESUME, **changes)


def launch(out: Path, *extra: str, algo: str = "ctop") -> ForkedCli:
    """``ctoprl train`` of HOPPER_RESUME into ``out``, in a real process (:class:`ForkedCli`:
    it leads its own process group, for ``os.killpg``)."""
    return ForkedCli(["train", "--out", str(out), "--algo", algo, *resume_args(), *extra])


def finish(proc: ForkedCli) -> None:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{out}\n{err}"


def rows_after(path: Path, step: int) -> bool:
    try:
        return any(int(r["env_step"]) > step for r in csv.DictReader(open(path)))
    except (OSError, ValueError, KeyError):
        return False


def kill_after(proc: ForkedCli, ckpt_file: Path, log: Path, step: int) -> None:
    """SIGKILL ``proc`` once ``ckpt_file`` exists and ``log`` has a row past ``step``."""
    deadline = time.monotonic() + 240
    while not (ckpt_file.exists() and rows_after(log, step)):
        assert proc.poll() is None, f"the run ended before the kill: {proc.communicate()}"
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL


def signal_after(proc: ForkedCli | subprocess.Popen, waits: dict[Path, int], sig: int,
                 group: bool = False) -> None:
    """Send ``sig`` once every run folder ``d`` has logged an episode past ``waits[d]``;
    ``group``: to the run's whole process group, else to its main process alone."""
    deadline = time.monotonic() + 240
    while not all(rows_after(d / "episodes.csv", step) for d, step in waits.items()):
        assert proc.poll() is None, f"the run ended before the signal: {proc.communicate()}"
        assert time.monotonic() < deadline, "the run did not get there"
        time.sleep(0.02)
    if group:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def quiet_train(cfg: TrainConfig, out: Path, **kwargs):
    """``train`` without progress, TensorBoard or plots."""
    return train(cfg, out, progress=False, tensorboard=False, write_plots=False, **kwargs)


# --------------------------------------------------------------------------- results folders
# Synthetic results for ctoprl.report (tests/test_report.py, test_cli_report.py, test_wandb.py)
PAPER_ENVS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5")
REPORT_ALGOS = ("ctop", "top-td3", "td3")


def make_run(
    root: Path,
    env: str,
    algo: str,
    seed: int,
    returns: list[float],
    *,
    every: int = 1000,
    total_steps: int | None = None,
    state: str = "finished",
    episodes: bool = False,
) -> Path:
    """A run folder as the training loop writes it: evaluations every ``every`` steps."""
    folder = root / env / algo / f"seed_{seed}"
    folder.mkdir(parents=True)
    steps = [every * (i + 1) for i in range(len(returns))]
    total = total_steps if total_steps is not None else steps[-1]
    cfg = {"algo": algo, "env": env, "seed": seed, "total_steps": total, "bandit_arms": "-1,0"}
    (folder / "config.json").write_text(json.dumps({"config": cfg, "versions": {},
                                                    "git_revision": "x"}))
    (folder / "status.json").write_text(json.dumps(
        {"state": state, "env_step": steps[-1], "total_steps": total, "message": ""}))
    with (folder / "evals.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", "return_mean", "return_std", "episodes", "wall_s"])
        for i, (s, r) in enumerate(zip(steps, returns, strict=True)):
            w.writerow([s, r, 1.0, 10, 0.5 * i])
    if episodes:
        _write_episodes(folder, algo, seed, steps[-1])
    return folder


def _write_episodes(folder: Path, algo: str, seed: int, last_step: int) -> None:
    """Episodes of uneven length per seed, so seeds do not share env_step values."""
    rng = np.random.default_rng(seed)
    ends = np.cumsum(rng.integers(50, 150, size=last_step // 100 + 2))
    ends = ends[ends <= last_step]
    cols = ["episode", "env_step", "return", "length", "beta"]
    cols += {"top-td3": ["arm", "p_0", "p_1"],
             "ctop": ["beta_bar", "delta", "feedback_norm", "grad"]}.get(algo, [])
    with (folder / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i, end in enumerate(ends):
            p0 = 0.5 + 0.4 * np.tanh(i / 10)
            extra = {"top-td3": [int(rng.random() > p0), p0, 1 - p0],
                     "ctop": [-0.5 + 0.01 * i, 0.1, 0.2, 0.02]}.get(algo, [])
            w.writerow([i, int(end), 10.0 * i, 100, -0.5] + extra)


def make_grid(root: Path, envs=PAPER_ENVS, seeds=3, episodes=False) -> dict:
    """envs x 3 algorithms x seeds; final score = base + 10 * seed, so means/stds are known."""
    finals = {}
    for t, env in enumerate(envs):
        for a, algo in enumerate(REPORT_ALGOS):
            base = 1000.0 * (t + 1) - 100.0 * a
            for seed in range(seeds):
                final = base + 10.0 * seed
                finals[(env, algo, seed)] = final
                make_run(root, env, algo, seed, [0.0, final / 2, final], episodes=episodes)
    return finals


