"""The training loop: one loop for one agent or a stack of agents, any algorithm.

Per env step, for every agent of the stack: pick an action (uniform during warm-up, else
the actor plus Gaussian noise), step its env, store the transition, make one update once
``learning_starts`` transitions are stored (all agents at once, one compiled call of the
:class:`~ctoprl.training.stack.Stack`), and at an episode's end ask its optimism
controller for the next episode's beta. Evaluations run on separate env instances.
Everything host-side (envs, controllers, counters, logs) lives in the agents
(:mod:`ctoprl.training.agent`); the math lives in :mod:`ctoprl.algo`.

A :class:`Trainer` is built fresh (:meth:`Trainer.fresh`) or from the checkpoints of its
run folders (:meth:`Trainer.resumed`); :meth:`Trainer.save` returns every agent's
snapshot and :meth:`Trainer.restore` takes them back.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config import ConfigError, TrainConfig, keep_run_values, learner, stack_key
from ..process.device import check_precision, resolve_device
from ..process.display import ProgressDisplay, ProgressOption, own_display
from ..process.signals import Stopped, requested, signal_name
from ..storage.checkpoints import checkpoint_path
from ..storage.files import read_json
from ..storage.names import CONFIG_FILE
from ..storage.runfolder import (
    RunState,
    check_new_run_dir,
    check_not_running,
    check_run_path,
    read_status,
)
from ..storage.schema import Snapshot
from ..storage.tracking import require_tracking
from .agent import Agent, build_agent
from .bias import EpisodeBias
from .builder import (
    held_draw_warning,
    learner_spec,
    no_updates_warning,
    options_of,
    resolve_at_start,
)
from .checkpointer import Checkpointer
from .envs import config_env, env_dims, episode_limit
from .evaluation import evaluate_policies
from .hooks import Callback, Evaluation, check_callbacks, stop_reason
from .metrics import TrainMetrics
from .outputs import RunOutputs
from .snapshot import (
    LoopCounters,
    agent_snapshot,
    check_snapshots,
    restore_agent,
    restore_replay,
    restore_state,
    saved_metrics,
    saved_next_action,
)
from .stack import make_stack

DIVERGED_LOSS = 1e12


class OutputError(RuntimeError):
    """The run's files cannot be written (a full or read-only disk): the run stops, failed."""


class Trainer:
    """Trains a stack of agents whose configs share :func:`ctoprl.config.stack_key`.

    Build one with :meth:`fresh` or :meth:`resumed`; every check runs before anything is
    written. ``progress`` (:data:`ctoprl.process.display.ProgressOption`): True for a display of
    its own (a bar on a terminal, else a plain line every 30 s; an
    :class:`~ctoprl.process.display.OwnDisplay` names the interval), False for none, or a
    callable given (agent env steps, sum of the last evaluations, how many) every 100 env
    steps, for a display elsewhere; ``write_plots``: the run's plots at the end;
    ``resume_hint``: how to go on after a stop by a signal, for the status message;
    ``callbacks``: called after each evaluation of each active agent, able to stop it
    (:mod:`ctoprl.training.hooks`)."""

    def __init__(self, configs: list[TrainConfig], run_dirs: list[Path],
                 progress: ProgressOption = True, tensorboard: bool = True,
                 write_plots: bool = False, resume_hint: str | None = None,
                 callbacks: Sequence[Callback] | None = None):
        self.configs, self.run_dirs = _checked_stack(configs, run_dirs)
        self.callbacks = check_callbacks(callbacks)
        self.tensorboard, self.write_plots = tensorboard, write_plots
        self.display = own_display(progress)  # its interval checked before any write
        self.report = progress if callable(progress) else None
        self.resume_hint = resume_hint or (
            f"resume with ctoprl train --resume {self.run_dirs[0]}" if len(self.run_dirs) == 1
            else "resume with train_group(..., resume=True)")
        probe = config_env(self.configs[0])  # checks the env id, its kwargs and its spaces
        self.obs_dim, self.act_dim = env_dims(probe)
        # A no-op for a planned run (the planner resolved it); a Trainer built directly
        # resolves spall's A from the env's episode limit here: config.json keeps it.
        self.configs = [resolve_at_start(c, probe) for c in self.configs]
        self.c0 = self.configs[0]
        # The stack's options in typed parts: what the loop reads (its members share them).
        self.options = options_of(self.c0)
        self.device = resolve_device(self.options.execution.device)
        max_episode_steps = episode_limit(probe)
        probe.close()
        for d in self.run_dirs:
            check_run_path(d)
        self.agents: list[Agent] = []
        init_gens = []
        for config, run_dir in zip(self.configs, self.run_dirs):
            agent, init_gen = build_agent(config, run_dir)
            self.agents.append(agent)
            init_gens.append(init_gen)
        self.spec = learner_spec(self.c0, self.obs_dim, self.act_dim)
        schedule = self.options.schedule
        self.stack = make_stack(self.spec, init_gens, [a.update_gen for a in self.agents],
                                min(schedule.buffer_size, schedule.total_steps), self.device,
                                compile=self.options.execution.compile)
        # The critic's bias at each episode's end (SPEC 8.3, 8.4): reads the stack only.
        self.episode_bias = EpisodeBias(self.stack, schedule.random_steps,
                                        self.options.optimiser.gamma, self.options.env.id,
                                        max_episode_steps)
        self.loop = LoopCounters()
        self.metrics = TrainMetrics(self.n, self.stack.extra_metrics)
        # The deterministic actions for the agents' current observations, when the last
        # update computed them (see make_update_fn's act_obs); None: the actor is called.
        self.next_action: np.ndarray | None = None
        self.checkpoints = Checkpointer(self.agents, self.stack.replay)
        self.outputs = RunOutputs(self.agents, self.spec,
                                  {"obs_dim": self.obs_dim, "act_dim": self.act_dim},
                                  self.device, tensorboard, write_plots,
                                  train_extra=self.stack.extra_metrics)
        self._open_logs: Callable[[], None] = self.outputs.start_fresh

    # -- the two ways to begin --
    @classmethod
    def fresh(cls, configs: list[TrainConfig], run_dirs: list[Path], overwrite: bool = False,
              **options: Any) -> Trainer:
        """A new run in each folder; ConfigError for a folder holding a run, unless
        ``overwrite`` (its run's files are removed when training starts)."""
        for d in run_dirs:
            check_new_run_dir(d, overwrite)
        warnings = [*map(held_draw_warning, configs), *map(no_updates_warning, configs)]
        for warning in sorted({w for w in warnings if w}):
            print(warning, file=sys.stderr)
        return cls(configs, run_dirs, **options)

    @classmethod
    def resumed(cls, configs: list[TrainConfig], run_dirs: list[Path],
                step: int | None = None, **options: Any) -> Trainer:
        """Every agent restored from its checkpoint of ``step`` (the step a plan chose),
        or without one of the newest env step all of them hold (ConfigError if one has
        none, or if a config differs from its run's in anything but a larger
        ``total_steps``), to go on from there."""
        for d in map(Path, run_dirs):  # the planner's rule; another host's run counts too
            check_not_running(d, read_status(d), remote_counts=True)
        # an unset A is the run's own (resolved when it started), not one of the new budget
        configs = [keep_run_values(c, (read_json(Path(d) / CONFIG_FILE) or {}).get("config"))
                   for c, d in zip(configs, run_dirs)]
        check_precision(configs, resume=True)  # in a resume's words (it keeps its precision)
        trainer = cls(configs, run_dirs, **options)
        trainer.restore(*Checkpointer.read(trainer.run_dirs, step))
        return trainer

    @property
    def n(self) -> int:
        return len(self.agents)

    @property
    def env_step(self) -> int:
        return self.loop.env_step

    # -- snapshots --
    def save(self) -> list[Snapshot]:
        """Every agent's snapshot of the current env step (its logs flushed first)."""
        positions = [a.logger.positions() for a in self.agents]
        self.loop.wall_s = time.perf_counter() - self._t0
        metrics = (self.metrics.sums, self.metrics.counts)
        return [agent_snapshot(a, i, self.stack, self.loop, metrics, positions[i],
                               self.next_action) for i, a in enumerate(self.agents)]

    def restore(self, step: int, snapshots: list[Snapshot]) -> None:
        """Load the members' snapshots of ``step`` into this freshly built trainer."""
        check_snapshots(self.configs, self.spec, self.run_dirs, step, snapshots)
        paths = [str(checkpoint_path(d, step)) for d in self.run_dirs]
        where = f"checkpoints {', '.join(repr(p) for p in paths)}"
        self.stack.state = restore_state(self.stack.state, snapshots, where)
        restore_replay(self.stack.replay, self.run_dirs, snapshots, where)
        for agent, p, path in zip(self.agents, snapshots, paths):
            restore_agent(agent, p, f"checkpoint {path!r}")
        loop = snapshots[0].loop
        self.loop = LoopCounters(loop.env_step, loop.n_updates, loop.eval_index, loop.wall_s)
        self.stack.n_updates = self.loop.n_updates
        self.next_action = saved_next_action(snapshots)
        self.metrics.restore(*saved_metrics(snapshots))
        self.checkpoints.step = step
        positions = [dict(p.logs) for p in snapshots]
        self._open_logs = lambda: self._reopen(step, positions)

    # -- the run --
    def run(self) -> list[dict[str, Any]]:
        """Train to ``total_steps``. Stopped by a signal that
        :func:`ctoprl.process.signals.stop_on_signals` records (SIGINT, SIGTERM or
        SIGUSR1; installed once where the process starts: the command line, a worker
        process, ``ctoprl.train``/``train_group``; around a Trainer of your own, enter it
        yourself): the checkpoint of the current env step is written, every active agent
        is marked interrupted, and :class:`ctoprl.process.signals.Stopped` is raised."""
        self._t0 = time.perf_counter() - self.loop.wall_s
        try:
            self._open_logs()
            if any(learner(c.algo).optimism == "bias" for c in self.configs):  # it stalls
                self.episode_bias.note()
            self._loop()
        except Stopped as exc:
            self._finish_all(RunState.INTERRUPTED, str(exc))
            raise
        except KeyboardInterrupt:
            self._finish_all(RunState.INTERRUPTED, "stopped by the user")
            raise
        except OSError as exc:  # a full or unwritable output disk
            self._finish_all(RunState.FAILED, f"cannot write the run's files: {exc}")
            raise OutputError(f"cannot write the run's files: {exc}") from exc
        except Exception as exc:
            self._finish_all(RunState.FAILED, f"{type(exc).__name__}: {exc}")
            raise
        try:
            self._finish_all(RunState.FINISHED, "")
        except OSError as exc:  # the final checkpoint is written: a resume finishes it
            raise OutputError(f"cannot write the run's final files: {exc}") from exc
        return self.outputs.results()

    def _reopen(self, step: int, positions: list[dict[str, int]]) -> None:
        """A resume: the checkpoints past ``step`` dropped, the logs cut back to it."""
        self.checkpoints.drop_newer(step)
        self.outputs.reopen(step, positions)

    def _loop(self) -> None:
        total = self.options.schedule.total_steps
        bar = self._progress_bar()
        self.metrics.start_timing()
        try:
            while self.env_step < total:
                # A stop signal is acted on here, between env steps, where everything the
                # checkpoint holds is consistent (as for a periodic checkpoint).
                if requested() is not None:
                    self._stop()
                ended, next_obs = self._collect()
                self._learn(next_obs)
                for i, agent in enumerate(self.agents):
                    if i in ended and agent.active:
                        agent.end_episode(self.env_step, self.episode_bias(
                            i, agent.episode_length, self.env_step))
                    agent.obs = next_obs[i]
                self._periodic(bar)
                if not any(a.active for a in self.agents):
                    break
        finally:
            if bar is not None:
                bar.close()

    # -- one env step: collect, learn, periodic work --
    def _collect(self) -> tuple[list[int], np.ndarray]:
        """Act and step every active env, store the transitions, restart ended episodes:
        the agents whose episode ended and every agent's next observation."""
        t = self.env_step
        actions = self._actions(t)
        next_obs, rewards, terms, ended = self._step_envs(t, actions)
        obs = np.stack([a.obs for a in self.agents])
        self.stack.replay.add(obs, actions, rewards, next_obs, terms)
        self.loop.env_step = t + 1
        for agent in self.agents:
            if agent.active:
                agent.env_step = self.env_step
        # Ended episodes restart before the update, so that the update can also compute
        # the next action, on every agent's next observation.
        for i in ended:
            next_obs[i] = self.agents[i].reset_env()
        return ended, next_obs

    def _actions(self, t: int) -> np.ndarray:
        if t < self.options.schedule.random_steps:
            return np.stack([a.explore_rng.uniform(-1.0, 1.0, self.act_dim)
                             for a in self.agents]).astype(np.float32)
        # next_action: the policy at these obs as the last update computed it, or None
        return self.stack.explore(self.next_action, np.stack([a.obs for a in self.agents]),
                                  [a.explore_rng for a in self.agents], self.options.family)

    def _step_envs(self, t: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray, list[int]]:
        """Step every active agent's env: next observations, rewards, terminations, and
        the agents whose episode ended."""
        next_obs = np.empty((self.n, self.obs_dim), dtype=np.float32)
        rewards = np.zeros(self.n, dtype=np.float32)
        terms = np.zeros(self.n, dtype=np.float32)
        ended = []
        for i, agent in enumerate(self.agents):
            step = agent.step_env(actions[i]) if agent.active else None
            if step is None:
                if agent.active:
                    agent.fail("env returned a non-finite observation or reward at env step "
                               f"{t + 1}", self.env_step)
                next_obs[i] = agent.obs
                continue
            next_obs[i], rewards[i], terms[i] = step[0], step[1], float(step[2])
            if step[3]:
                ended.append(i)
        return next_obs, rewards, terms, ended

    def _learn(self, next_obs: np.ndarray) -> None:
        """One update per env step once enough is stored (beta: the running episode's)."""
        self.next_action = None
        if self.stack.replay.size < self.options.schedule.learning_starts:
            return
        betas = torch.tensor([a.beta for a in self.agents], dtype=torch.float32)
        metrics = self.stack.update(self.options.optimiser.batch_size, self.options.family,
                                    betas, next_obs)
        self.metrics.add(metrics)
        self.next_action = self.stack.policy_cache(metrics)

    def _periodic(self, bar) -> None:
        """The work due at this env step: train.csv, evaluation, checkpoint, progress."""
        schedule, step = self.options.schedule, self.env_step
        total = schedule.total_steps
        self.metrics.steps += 1
        if step % schedule.log_every == 0 and self.metrics.counts[0] > 0:
            self._log_train()
        if step % schedule.eval_every == 0 or step == total:
            self._evaluate()
        if step % self.options.execution.checkpoint_every == 0 or step == total:
            self._checkpoint()
        if step % 100 == 0 or step == total:
            self._show_progress(bar)

    def _log_train(self) -> None:
        rows = self.metrics.rows(self.env_step)
        for agent, row in zip(self.agents, rows):
            if not agent.active:
                continue
            agent.logger.log_train(row)
            critic = row["critic_loss"]
            if not math.isfinite(critic) or abs(critic) > DIVERGED_LOSS:
                agent.fail(f"critic loss diverged ({critic:.3g}) at env step {self.env_step}",
                           self.env_step)
        self.metrics.reset()

    def _evaluate(self) -> None:
        """Every agent's evaluation episodes side by side, one actor call per step."""
        self.loop.eval_index += 1
        scores = evaluate_policies(self.stack.act_fn, self.stack.state["actor"],
                                   [a.eval_envs for a in self.agents],
                                   [a.scaler for a in self.agents],
                                   [a.options.seed for a in self.agents],
                                   self.loop.eval_index, self.device)
        for i, (agent, returns) in enumerate(zip(self.agents, scores)):
            if not agent.active:
                continue
            agent.last_eval = float(np.mean(returns))
            agent.logger.log_eval({"env_step": self.env_step, "return_mean": agent.last_eval,
                                   "return_std": float(np.std(returns)),
                                   "episodes": len(returns),
                                   "wall_s": time.perf_counter() - self._t0})
            agent.report_running(self.env_step)
            self._after_evaluation(i, returns)

    def _after_evaluation(self, i: int, returns) -> None:
        """The evaluation hooks of agent ``i``: its best model, then whether it stops."""
        agent = self.agents[i]
        new_best = agent.last_eval > agent.best_eval
        agent.best_eval = max(agent.best_eval, agent.last_eval)
        event = Evaluation(i, agent.config, agent.run_dir, self.env_step, agent.last_eval,
                           float(np.std(returns)), tuple(float(r) for r in returns),
                           agent.best_eval, new_best,
                           lambda path: self.outputs.save_model(i, path, self.stack.state))
        reason = stop_reason(event, self.callbacks)
        if reason is not None:
            self.outputs.write_final(i, self.stack.state)
            agent.stop(reason, self.env_step)

    def _checkpoint(self) -> None:
        """Every agent's checkpoint of this env step, then the old ones dropped."""
        self.checkpoints.write(self.env_step, self.save)

    def _stop(self) -> None:
        """Checkpoint the current env step (unless just done) and raise Stopped."""
        signum = requested()
        if self.env_step > 0 and self.checkpoints.step != self.env_step:
            self._checkpoint()  # at step 0 there is nothing to keep
        raise Stopped(signum, f"stopped by {signal_name(signum)} at env step "
                              f"{self.env_step}; {self.resume_hint}")

    # -- progress and the end --
    def _progress_bar(self) -> ProgressDisplay | None:
        if self.display is None:
            return None
        algos = "+".join(sorted({a.options.algo for a in self.agents}))
        return ProgressDisplay(self.options.schedule.total_steps, initial=self.env_step,
                               unit="step", desc=f"{algos} {self.options.env.id}",
                               every_s=self.display.every_s)

    def _show_progress(self, bar: ProgressDisplay | None) -> None:
        """The display of this process, or the report to another's (reads counts only)."""
        scores = [a.last_eval for a in self.agents if math.isfinite(a.last_eval)]
        if self.report is not None:
            self.report(sum(a.env_step for a in self.agents), float(sum(scores)), len(scores))
        if bar is not None:
            bar.update(self.env_step, float(np.mean(scores)) if scores else None,
                       self._postfix(scores))

    def _postfix(self, scores: list[float]) -> dict[str, str]:
        post = {"eval": f"{np.mean(scores):.1f}" if scores else "-"}
        if self.spec.kind == "top":
            post["beta"] = f"{np.mean([a.beta for a in self.agents]):+.3f}"
        if self.n > 1:
            post["agents"] = str(sum(a.active for a in self.agents))
        return post

    def _finish_all(self, state: str, message: str) -> None:
        self.outputs.finish_all(state, message, self.stack.state)


def _checked_stack(configs: list[TrainConfig], run_dirs: list[Path]
                   ) -> tuple[list[TrainConfig], list[Path]]:
    """Resolved configs that can share a stack, and one distinct folder for each."""
    if not configs or len(configs) != len(run_dirs):
        raise ValueError("one run folder per config")
    configs = [c.resolved() for c in configs]
    if len({stack_key(c) for c in configs}) != 1:
        raise ConfigError("agents of one stack must share env, shapes and schedule")
    require_tracking(configs)  # --wandb without wandb: one line, before any work
    check_precision(configs)  # bf16 where it is emulated: one line, unless allowed
    run_dirs = [Path(d) for d in run_dirs]
    if len(set(run_dirs)) != len(run_dirs):
        raise ConfigError("two agents of the stack would write the same folder")
    return configs, run_dirs


