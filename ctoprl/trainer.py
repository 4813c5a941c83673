"""The training loop: one loop for one agent or a stack of agents, any algorithm.

Per env step, for every agent of the stack: pick an action (uniform during
warm-up, else the actor plus Gaussian noise), step its env, store the
transition, make one update once ``learning_starts`` transitions are stored
(all agents at once, one compiled call), and at an episode's end ask its
optimism controller for the next episode's beta. Evaluations run on separate
env instances. Everything host-side (envs, controllers, counters, logs) lives
here; the math lives in :mod:`ctoprl.learner`.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .algo.controllers import OptimismController
from .algo.learner import init_agent_state, make_act_fn, make_update_fn
from .config import ConfigError, TrainConfig
from .storage.logs import RunLogger
from .storage.runfolder import is_run_dir
from .training.builder import learner_spec, make_controller
from .training.envs import ActionScaler, env_dims, make_env
from .training.evaluation import evaluate_policies
from .training.plots import plot_run
from .training.replay import StackedReplay
from .training.seeding import agent_seeds
from .training.stopping import Stopped, requested, signal_name, stop_on_signals

RUN_FILES = ("config.json", "status.json", "evals.csv", "episodes.csv", "train.csv",
             "final_model.pt", "learning_curve.png", "beta.png")
DIVERGED_LOSS = 1e12


class RunFailure(RuntimeError):
    """An agent's run cannot go on (NaN observations, a diverging loss)."""


class OutputError(RuntimeError):
    """The run's files cannot be written (a full or read-only disk): the run stops, failed."""


def group_key(config: TrainConfig) -> tuple:
    """Agents with equal keys share shapes, math and schedule, so they can share a stack."""
    c = config
    return (c.env, c.is_top, c.actor_hidden, c.critic_hidden, c.n_quantiles if c.is_top else 1,
            c.gamma, c.tau, c.actor_lr, c.critic_lr, c.target_noise, c.target_noise_clip,
            c.kappa, c.sigma_eps, c.batch_size, c.policy_delay, c.random_steps,
            c.learning_starts, c.total_steps, c.buffer_size, c.exploration_noise,
            c.eval_every, c.eval_episodes, c.log_every, c.compile, c.device, c.precision,
            c.checkpoint_every, c.flush_denormal)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for but no CUDA device is available")
    return torch.device(name)


# ---------------------------------------------------------------------------
# Host-side state of one agent


@dataclass
class AgentRun:
    config: TrainConfig
    run_dir: Path
    env: Any
    eval_envs: list
    scaler: ActionScaler
    controller: OptimismController
    explore_rng: np.random.Generator
    update_gen: torch.Generator
    logger: RunLogger | None = None
    obs: np.ndarray | None = None
    beta: float = 0.0
    episode: int = 0
    episode_return: float = 0.0
    episode_length: int = 0
    last_eval: float = float("nan")
    active: bool = True
    env_step: int = 0
    extra: dict = field(default_factory=dict)
    # The training env's last reset ({"seed": s} or {"rng": np_random state before it})
    # and the env actions played since: enough to rebuild the env exactly on a resume.
    env_reset: dict = field(default_factory=dict)
    env_actions: list = field(default_factory=list)


def flat_obs(obs) -> np.ndarray:
    """Observations as the agent sees them: flat float32 (MuJoCo returns float64)."""
    return np.asarray(obs, dtype=np.float32).reshape(-1)


def prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    """Refuse a folder holding another run unless asked to overwrite it."""
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"output path {str(run_dir)!r} exists and is not a folder")
    if run_dir.is_dir() and is_run_dir(run_dir):
        if not overwrite:
            raise ConfigError(f"output folder {str(run_dir)!r} already holds a run; "
                              "pass --overwrite to replace it")
        for name in RUN_FILES:
            (run_dir / name).unlink(missing_ok=True)
        shutil.rmtree(run_dir / "tb", ignore_errors=True)
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)


# ---------------------------------------------------------------------------
# The group trainer


class GroupTrainer:
    """Trains a stack of agents whose configs share :func:`group_key`."""

    def __init__(self, configs: list[TrainConfig], run_dirs: list[Path],
                 overwrite: bool = False, progress: bool = True,
                 tensorboard: bool = True, write_plots: bool = False, resume: bool = False,
                 resume_hint: str | None = None):
        """``resume``: restore every agent from its checkpoint at the newest env step all
        of them hold (ConfigError if one has none, or if a config differs from its run's
        in anything but a larger ``total_steps``) and go on from there.

        ``resume_hint``: how to go on after a stop by a signal, for the status message
        (default: ``ctoprl train --resume`` of a solo run's folder)."""
        if not configs or len(configs) != len(run_dirs):
            raise ValueError("one run folder per config")
        if resume and overwrite:
            raise ConfigError("--resume and --overwrite exclude each other")
        self.resume = resume
        self.resume_info: dict[str, Any] | None = None
        self.configs = [c.resolved() for c in configs]
        keys = {group_key(c) for c in self.configs}
        if len(keys) != 1:
            raise ConfigError("agents of one group must share env, shapes and schedule")
        self.run_dirs = [Path(d) for d in run_dirs]
        if len(set(self.run_dirs)) != len(self.run_dirs):
            raise ConfigError("two agents of the group would write the same folder")
        self.progress, self.tensorboard, self.write_plots = progress, tensorboard, write_plots
        self.overwrite = overwrite
        self.resume_hint = resume_hint or (
            f"resume with ctoprl train --resume {self.run_dirs[0]}" if len(self.run_dirs) == 1
            else "resume with train_group(..., resume=True)")
        self.c0 = self.configs[0]
        self.device = resolve_device(self.c0.device)
        self._build()

    # -- construction: all checks before anything is written --
    def _build(self) -> None:
        c0 = self.c0
        probe = make_env(c0.env)  # checks the env id and its spaces
        obs_dim, act_dim = env_dims(probe)
        probe.close()
        for d in self.run_dirs:
            if d.exists() and is_run_dir(d) and not self.overwrite and not self.resume:
                raise ConfigError(f"output folder {str(d)!r} already holds a run; "
                                  "pass --overwrite to replace it (or --resume it)")
            if d.exists() and not d.is_dir():
                raise ConfigError(f"output path {str(d)!r} exists and is not a folder")
        if self.resume:
            self._check_not_running()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.spec = learner_spec(c0, obs_dim, act_dim)
        self.capacity = min(c0.buffer_size, c0.total_steps)
        self.agents: list[AgentRun] = []
        init_gens = []
        for config, run_dir in zip(self.configs, self.run_dirs):
            seeds = agent_seeds(config.seed)
            init_gens.append(torch.Generator().manual_seed(seeds["init"]))
            env = make_env(config.env)
            eval_envs = [make_env(config.env) for _ in range(config.eval_episodes)]
            self.agents.append(AgentRun(
                config=config, run_dir=run_dir, env=env, eval_envs=eval_envs,
                scaler=ActionScaler(env.action_space),
                controller=make_controller(config, np.random.default_rng(seeds["controller"])),
                explore_rng=np.random.default_rng(seeds["explore"]),
                update_gen=torch.Generator().manual_seed(seeds["update"]),
                extra={"env_seed": seeds["env"]}))
        self.state = init_agent_state(self.spec, init_gens, self.device)
        self.replay = StackedReplay(len(self.agents), self.capacity, obs_dim, act_dim,
                                    self.device)
        self.update_fn = make_update_fn(self.spec, compile=c0.compile, device=self.device)
        self.act_fn = make_act_fn(self.spec)
        self.n_updates = 0
        # The deterministic actions for the agents' current observations, when the last
        # update computed them (see make_update_fn's act_obs); None: call act_fn.
        self.next_action: np.ndarray | None = None
        self.env_step = 0
        self.eval_index = 0
        self.checkpoint_step = -1  # the env step of the newest checkpoint written or restored
        if self.resume:
            from .storage.checkpoints import group_checkpoints
            from .training.snapshot import restore_group

            step, payloads = group_checkpoints(self.run_dirs)
            restore_group(self, step, payloads)
            self.checkpoint_step = step
            del payloads

    def _check_not_running(self) -> None:
        from .storage.runfolder import effective_state, read_status

        for d in self.run_dirs:
            status = read_status(d)
            if (effective_state(status) == "running" and status
                    and int(status.get("pid", 0)) != os.getpid()):
                raise ConfigError(f"run {str(d)!r} is still running (pid {status['pid']}); "
                                  "stop it before resuming")

    @property
    def n(self) -> int:
        return len(self.agents)

    def plan(self) -> str:
        mem = StackedReplay.bytes_needed(self.n, self.capacity, self.obs_dim, self.act_dim)
        algos = sorted({a.config.algo for a in self.agents})
        return (f"group: {self.n} agent(s) [{', '.join(algos)}] on {self.c0.env}, "
                f"{self.c0.total_steps} steps, device {self.device}, "
                f"threads {torch.get_num_threads()}, replay {mem / 2**20:.0f} MiB")

    # -- the loop --
    def run(self) -> list[dict[str, Any]]:
        """Train to ``total_steps``. Stopped by SIGINT, SIGTERM or SIGUSR1 (in the main
        thread): the checkpoint of the current env step is written, every active agent is
        marked interrupted, and :class:`ctoprl.training.stopping.Stopped` is raised."""
        with stop_on_signals():
            return self._run()

    def _run(self) -> list[dict[str, Any]]:
        self._t0 = time.perf_counter()
        try:
            if self.resume_info is not None:
                self._reopen()
            else:
                self._start()
            self._loop()
        except Stopped as exc:
            self._finish_all("interrupted", str(exc))
            raise
        except KeyboardInterrupt:
            self._finish_all("interrupted", "stopped by the user")
            raise
        except OSError as exc:  # a full or unwritable output disk
            self._finish_all("failed", f"cannot write the run's files: {exc}")
            raise OutputError(f"cannot write the run's files: {exc}") from exc
        except Exception as exc:
            self._finish_all("failed", f"{type(exc).__name__}: {exc}")
            raise
        try:
            self._finish_all("finished", "")
        except OSError as exc:  # the final checkpoint is written: a resume finishes it
            raise OutputError(f"cannot write the run's final files: {exc}") from exc
        return self.results()

    def _start(self) -> None:
        for d in self.run_dirs:
            prepare_run_dir(d, self.overwrite)
        for agent in self.agents:
            agent.logger = RunLogger(agent.run_dir, agent.controller.columns, self.tensorboard)
            agent.logger.write_config(agent.config.to_dict(),
                                      {"obs_dim": self.obs_dim, "act_dim": self.act_dim})
            agent.logger.status("running", 0, agent.config.total_steps)
            agent.env_reset, agent.env_actions = {"seed": agent.extra["env_seed"]}, []
            agent.obs = flat_obs(agent.env.reset(seed=agent.extra["env_seed"])[0])
            agent.beta = agent.controller.begin_episode()

    def _reopen(self) -> None:
        """A resume: cut the logs back to the checkpoint and go on writing them."""
        from .storage.checkpoints import prune_checkpoints
        from .storage.logs import LogPositionError

        info = self.resume_info
        step = info["step"]
        self._t0 -= info["wall_s"]
        for agent, positions in zip(self.agents, info["positions"]):
            prune_checkpoints(agent.run_dir, newer_than=step, capacity=self.replay.capacity)
            try:
                agent.logger = RunLogger(agent.run_dir, agent.controller.columns,
                                         self.tensorboard, positions=positions,
                                         purge_step=step + 1)
            except LogPositionError as exc:
                raise ConfigError(f"cannot resume {str(agent.run_dir)!r}: {exc}") from None
            agent.logger.note_resume(agent.config.to_dict(), step)
            if agent.active:
                agent.logger.status("running", agent.env_step, agent.config.total_steps,
                                    last_eval=agent.last_eval, checkpoint_step=step)

    def _checkpoint(self, metric_sums: torch.Tensor, counts: list[int]) -> None:
        """Write every agent's checkpoint of this env step, then drop the old ones."""
        from .storage.checkpoints import prune_checkpoints
        from .training.snapshot import write_agent_checkpoint

        positions = [a.logger.positions() for a in self.agents]
        wall_s = time.perf_counter() - self._t0
        for i in range(self.n):
            write_agent_checkpoint(self, i, positions[i], metric_sums, counts, wall_s)
        self.checkpoint_step = self.env_step
        for agent in self.agents:  # only once all members hold the new step
            prune_checkpoints(agent.run_dir, capacity=self.replay.capacity)
            if agent.active:
                agent.logger.status("running", agent.env_step, agent.config.total_steps,
                                    last_eval=agent.last_eval, checkpoint_step=self.env_step)

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=self.c0.total_steps, initial=self.env_step, unit="step",
                    dynamic_ncols=True,
                    desc=f"{'+'.join(sorted({a.config.algo for a in self.agents}))} "
                         f"{self.c0.env}")

    def _loop(self) -> None:
        c0 = self.c0
        total = c0.total_steps
        bar = self._progress_bar()
        metric_sums = torch.zeros(3, self.n, dtype=torch.float64)
        counts = [0, 0]  # critic updates, actor updates in the current log interval
        if self.resume_info is not None:  # the log interval in progress at the checkpoint
            metric_sums = self.resume_info["metric_sums"].clone()
            counts = list(self.resume_info["counts"])
        interval_start, interval_steps = time.perf_counter(), 0
        betas = torch.zeros(self.n)
        while self.env_step < total:
            # A stop signal is acted on here, between env steps, where everything the
            # checkpoint holds is consistent (as for a periodic checkpoint).
            if requested() is not None:
                if bar is not None:
                    bar.close()
                self._stop(metric_sums, counts)
            t = self.env_step
            actions = self._actions(t)
            next_obs, rewards, terms, ended = self._step_envs(t, actions)
            obs = np.stack([a.obs for a in self.agents])
            self.replay.add(obs, actions, rewards, next_obs, terms)
            self.env_step = t + 1
            for agent in self.agents:
                if agent.active:
                    agent.env_step = self.env_step
            # Ended episodes restart before the update, so that the update can also compute
            # the next action, on every agent's next observation.
            for i in ended:
                agent = self.agents[i]
                agent.env_reset = {"rng": agent.env.unwrapped.np_random.bit_generator.state}
                agent.env_actions = []
                next_obs[i] = flat_obs(agent.env.reset()[0])

            self._learn(betas, next_obs, metric_sums, counts)
            for i, agent in enumerate(self.agents):
                if i in ended:
                    self._end_episode(agent)
                agent.obs = next_obs[i]

            interval_steps += 1
            if self.env_step % c0.log_every == 0 and counts[0] > 0:
                now = time.perf_counter()
                self._log_train(metric_sums, counts, interval_steps / (now - interval_start))
                metric_sums.zero_()
                counts = [0, 0]
                interval_start, interval_steps = now, 0
            if self.env_step % c0.eval_every == 0 or self.env_step == total:
                self._evaluate()
            if self.env_step % c0.checkpoint_every == 0 or self.env_step == total:
                self._checkpoint(metric_sums, counts)
            if bar is not None and (self.env_step % 100 == 0 or self.env_step == total):
                bar.update(self.env_step - bar.n)
                bar.set_postfix(self._postfix(), refresh=False)
            if not any(a.active for a in self.agents):
                break
        if bar is not None:
            bar.close()

    def _learn(self, betas: torch.Tensor, next_obs: np.ndarray, metric_sums: torch.Tensor,
               counts: list[int]) -> None:
        """One update per env step once enough is stored (beta: the running episode's);
        its metrics add to the log interval's sums and counts."""
        self.next_action = None
        if self.replay.size < self.c0.learning_starts:
            return
        for i, agent in enumerate(self.agents):
            betas[i] = agent.beta
        metrics = self._update(betas, next_obs)
        metric_sums[0] += metrics["critic_loss"].double()
        metric_sums[2] += metrics["q_mean"].double()
        counts[0] += 1
        if "actor_update" in metrics:
            metric_sums[1] += metrics["actor_loss"].double()
            counts[1] += 1
        self.next_action = metrics["action"].numpy()

    def _step_envs(self, t: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray, list[int]]:
        """Step every active agent's env: next observations, rewards, terminations, and
        the agents whose episode ended."""
        next_obs = np.empty((self.n, self.obs_dim), dtype=np.float32)
        rewards = np.zeros(self.n, dtype=np.float32)
        terms = np.zeros(self.n, dtype=np.float32)
        ended = []
        for i, agent in enumerate(self.agents):
            if not agent.active:
                next_obs[i] = agent.obs
                continue
            env_action = agent.scaler.to_env(actions[i])
            agent.env_actions.append(env_action)
            o2, r, term, trunc, _ = agent.env.step(env_action)
            o2 = np.asarray(o2, dtype=np.float32).reshape(-1)
            if not np.all(np.isfinite(o2)) or not math.isfinite(float(r)):
                self._fail(agent, f"env returned a non-finite observation or reward "
                                  f"at env step {t + 1}")
                next_obs[i] = agent.obs
                continue
            next_obs[i], rewards[i], terms[i] = o2, r, float(term)
            agent.episode_return += float(r)
            agent.episode_length += 1
            if term or trunc:
                ended.append(i)
        return next_obs, rewards, terms, ended

    def _stop(self, metric_sums: torch.Tensor, counts: list[int]) -> None:
        """Checkpoint the current env step (unless just done) and raise Stopped."""
        signum = requested()
        if self.env_step > 0 and self.checkpoint_step != self.env_step:
            self._checkpoint(metric_sums, counts)  # at step 0 there is nothing to keep
        raise Stopped(signum, f"stopped by {signal_name(signum)} at env step "
                              f"{self.env_step}; {self.resume_hint}")

    def _actions(self, t: int) -> np.ndarray:
        if t < self.c0.random_steps:
            return np.stack([a.explore_rng.uniform(-1.0, 1.0, self.act_dim)
                             for a in self.agents]).astype(np.float32)
        if self.next_action is not None:  # computed by the last update, for these obs
            mean = self.next_action
        else:
            obs = torch.as_tensor(np.stack([a.obs for a in self.agents]), device=self.device)
            mean = self.act_fn(self.state["actor"], obs).cpu().numpy()
        noise = np.stack([a.explore_rng.normal(0.0, self.c0.exploration_noise, self.act_dim)
                          for a in self.agents])
        return np.clip(mean + noise, -1.0, 1.0).astype(np.float32)

    def _update(self, betas: torch.Tensor, next_obs: np.ndarray) -> dict[str, torch.Tensor]:
        gens = [a.update_gen for a in self.agents]
        indices = self.replay.sample_indices(self.c0.batch_size, gens)
        noise = torch.stack([torch.randn(self.c0.batch_size, self.act_dim, generator=g)
                             for g in gens]).to(self.device)
        batch = self.replay.gather(indices)
        self.n_updates += 1
        update_actor = self.n_updates % self.c0.policy_delay == 0
        self.state, metrics = self.update_fn(self.state, batch, betas.to(self.device), noise,
                                             update_actor,
                                             torch.as_tensor(next_obs, device=self.device))
        metrics = {k: v.detach().cpu() for k, v in metrics.items()}
        if update_actor:
            metrics["actor_update"] = torch.ones(1)
        return metrics

    def _end_episode(self, agent: AgentRun) -> None:
        if not agent.active:
            return
        agent.episode += 1
        row = {"episode": agent.episode, "env_step": self.env_step,
               "return": agent.episode_return, "length": agent.episode_length}
        row.update(agent.controller.end_episode(agent.episode_return))
        agent.logger.log_episode(row)
        agent.episode_return, agent.episode_length = 0.0, 0
        agent.beta = agent.controller.begin_episode()

    def _log_train(self, sums: torch.Tensor, counts: list[int], steps_per_s: float) -> None:
        critic = (sums[0] / counts[0]).tolist()
        actor = (sums[1] / counts[1]).tolist() if counts[1] else [float("nan")] * self.n
        q_mean = (sums[2] / counts[0]).tolist()
        for i, agent in enumerate(self.agents):
            if not agent.active:
                continue
            agent.logger.log_train({"env_step": self.env_step, "critic_loss": critic[i],
                                    "actor_loss": actor[i], "q_mean": q_mean[i],
                                    "steps_per_s": steps_per_s})
            if not math.isfinite(critic[i]) or abs(critic[i]) > DIVERGED_LOSS:
                self._fail(agent, f"critic loss diverged ({critic[i]:.3g}) "
                                  f"at env step {self.env_step}")

    # -- evaluation: every agent's episodes run side by side, one actor call per step --
    def _evaluate(self) -> None:
        self.eval_index += 1
        scores = evaluate_policies(self.act_fn, self.state["actor"],
                                   [a.eval_envs for a in self.agents],
                                   [a.scaler for a in self.agents],
                                   [a.config.seed for a in self.agents],
                                   self.eval_index, self.device)
        for agent, returns in zip(self.agents, scores):
            if not agent.active:
                continue
            agent.last_eval = float(np.mean(returns))
            agent.logger.log_eval({"env_step": self.env_step, "return_mean": agent.last_eval,
                                   "return_std": float(np.std(returns)),
                                   "episodes": len(returns),
                                   "wall_s": time.perf_counter() - self._t0})
            agent.logger.status("running", self.env_step, agent.config.total_steps,
                                last_eval=agent.last_eval)

    def _postfix(self) -> dict[str, str]:
        scores = [a.last_eval for a in self.agents if math.isfinite(a.last_eval)]
        post = {"eval": f"{np.mean(scores):.1f}" if scores else "-"}
        if self.spec.kind == "top":
            post["beta"] = f"{np.mean([a.beta for a in self.agents]):+.3f}"
        if self.n > 1:
            post["agents"] = str(sum(a.active for a in self.agents))
        return post

    def _fail(self, agent: AgentRun, message: str) -> None:
        agent.active = False
        agent.logger.status("failed", self.env_step, agent.config.total_steps, message)
        print(f"ctoprl: run {agent.run_dir} failed: {message}", flush=True)

    def _finish_all(self, state: str, message: str) -> None:
        for i, agent in enumerate(self.agents):
            if agent.logger is None:
                continue
            if agent.active:
                if state == "finished":
                    self._save_model(i, agent)
                    if self.write_plots:
                        plot_run(agent.run_dir)
                try:
                    agent.logger.status(state, agent.env_step, agent.config.total_steps,
                                        message, last_eval=agent.last_eval)
                except OSError as exc:
                    if state == "finished":
                        raise
                    print(f"ctoprl: cannot write the status of {agent.run_dir}: {exc}",
                          file=sys.stderr, flush=True)
            try:
                agent.logger.close()
            except OSError:
                if state == "finished":
                    raise
            agent.env.close()
            for e in agent.eval_envs:
                e.close()

    def _save_model(self, i: int, agent: AgentRun) -> None:
        from .training.models import save_model

        save_model(agent.run_dir / "final_model.pt", self.spec, self.state, i, agent.config)

    def results(self) -> list[dict[str, Any]]:
        return [{"run_dir": str(a.run_dir), "algo": a.config.algo, "seed": a.config.seed,
                 "env": a.config.env, "final_eval": a.last_eval,
                 "state": "finished" if a.active else "failed"} for a in self.agents]


# ---------------------------------------------------------------------------
# Public entry points


def configure_torch(config: TrainConfig) -> None:
    """The process-wide torch settings a run asks for: threads and flush-to-zero.

    Flush-to-zero is a per-thread CPU mode that torch's worker threads copy when they
    start, so it reaches them only when set before torch's first parallel operation:
    the CLI and the sweep's workers call this first thing. In your own process call
    :func:`torch.set_flush_denormal` at the top of the script for the same effect.
    """
    torch.set_num_threads(config.threads or os.cpu_count() or 1)
    torch.set_flush_denormal(config.flush_denormal)


def train(config: TrainConfig, out: str | Path, overwrite: bool = False,
          progress: bool = True, tensorboard: bool = True,
          write_plots: bool = True, resume: bool = False) -> dict[str, Any]:
    """Train one agent into the folder ``out``; returns its result summary.

    ``resume``: go on from the run's newest valid checkpoint in ``out`` (the config must
    be the run's, but ``total_steps`` may be raised to extend it).

    Called in the main thread, SIGINT, SIGTERM and SIGUSR1 stop the run after a checkpoint
    of the current env step and raise :class:`ctoprl.training.stopping.Stopped`; the previous
    signal handlers are restored on return."""
    config = config.resolved()
    configure_torch(config)
    with stop_on_signals():  # from here: a stop signal while the envs are built counts too
        trainer = GroupTrainer([config], [Path(out)], overwrite=overwrite, progress=progress,
                               tensorboard=tensorboard, write_plots=write_plots, resume=resume)
        return trainer.run()[0]


def train_group(configs: list[TrainConfig], run_dirs: list[Path], **kwargs) -> list[dict]:
    """Train agents that share :func:`group_key` as one stack."""
    configure_torch(configs[0])
    with stop_on_signals():
        return GroupTrainer(configs, run_dirs, **kwargs).run()
