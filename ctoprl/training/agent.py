"""The host-side state of one agent: its envs, controller, random streams, counters, logs.

The learner's state (parameters, targets, Adam moments) lives in the :class:`Stack`; an
:class:`Agent` holds everything else of one member of it, and the steps that change it.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..algo.controllers import OptimismController
from ..config import TrainConfig
from ..options import RunOptions
from ..storage.logs import RunLogger
from ..storage.runfolder import RunState
from .builder import make_controller, options_of
from .envs import ActionScaler, config_env
from .seeding import agent_seeds, env_rng_state, reset_seeded


def flat_obs(obs) -> np.ndarray:
    """Observations as the agent sees them: flat float32 (MuJoCo returns float64)."""
    return np.asarray(obs, dtype=np.float32).reshape(-1)


@dataclass
class Agent:
    config: TrainConfig
    run_dir: Path
    env: Any
    eval_envs: list
    scaler: ActionScaler
    controller: OptimismController
    explore_rng: np.random.Generator
    update_gen: torch.Generator
    env_seed: int
    logger: RunLogger | None = None
    obs: np.ndarray | None = None
    beta: float = 0.0
    episode: int = 0
    episode_return: float = 0.0
    episode_length: int = 0
    last_eval: float = float("nan")
    best_eval: float = -math.inf  # the best evaluation mean of the run so far
    active: bool = True
    # Why an agent is no longer active: "failed" or "stopped" (training.hooks); "" if it is.
    outcome: str = ""
    message: str = ""  # the reason it failed or stopped
    env_step: int = 0
    # The training env's last reset ({"seed": s}, or its random state before it: see
    # seeding.env_rng_state)
    # and the env actions played since: enough to rebuild the env exactly on a resume.
    env_reset: dict = field(default_factory=dict)
    env_actions: list = field(default_factory=list)
    # The replay chunks on disk that hold this agent's buffer: [(first, end), ...].
    replay_chunks: list = field(default_factory=list)
    # The config in typed parts (ctoprl.options): what the agent reads; ``config`` is the
    # flat form that config.json keeps.
    options: RunOptions = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.options = options_of(self.config)

    # -- the episode --
    def begin(self) -> None:
        """The first episode of a fresh run: reset the env with the agent's env seed."""
        obs, seed = reset_seeded(self.env, self.env_seed)  # the seed the env took
        self.env_reset, self.env_actions = {"seed": seed}, []
        self.obs = flat_obs(obs)
        self.begin_controller_episode(0)

    def begin_controller_episode(self, start_step: int) -> None:
        """The beta of the episode that starts at env step ``start_step``; it counts for the
        learning clock (SPEC 8.0) once the random warm-up is over."""
        counted = start_step >= (self.options.schedule.random_steps or 0)
        self.beta = self.controller.begin_episode(counted)

    def step_env(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool] | None:
        """Play ``action`` (in [-1, 1]): (next obs, reward, terminated, episode ended), or
        None when the env returned a non-finite observation or reward."""
        env_action = self.scaler.to_env(action)
        self.env_actions.append(env_action)
        o2, r, term, trunc, _ = self.env.step(env_action)
        o2 = flat_obs(o2)
        if not np.all(np.isfinite(o2)) or not math.isfinite(float(r)):
            return None
        self.episode_return += float(r)
        self.episode_length += 1
        return o2, float(r), bool(term), bool(term or trunc)

    def reset_env(self) -> np.ndarray:
        """A new episode's first observation (the env's RNG state is kept for a resume)."""
        self.env_reset = env_rng_state(self.env)
        self.env_actions = []
        return flat_obs(self.env.reset()[0])

    def end_episode(self, env_step: int, q_bias: float | None = None) -> None:
        """Log the ended episode with its controller's row and its critic bias ``q_bias``
        (None: not measured, an empty cell), and draw the next beta."""
        if not self.active:
            return
        self.episode += 1
        row = {"episode": self.episode, "env_step": env_step,
               "return": self.episode_return, "length": self.episode_length}
        try:
            self.controller.observe_bias(q_bias)
        except ValueError as exc:  # a bias it cannot learn from (ctop-bias): it fails alone,
            self.fail(f"{exc} at env step {env_step}", env_step)  # as a diverged loss does
            return
        row.update(self.controller.end_episode(self.episode_return))
        if q_bias is not None:
            row["q_bias"] = q_bias
        self.logger.log_episode(row)
        self.episode_return, self.episode_length = 0.0, 0
        self.begin_controller_episode(env_step)

    # -- status --
    @property
    def total_steps(self) -> int:
        return self.options.schedule.total_steps

    def fail(self, message: str, env_step: int) -> None:
        self.active, self.outcome, self.message = False, RunState.FAILED, message
        self.logger.status(RunState.FAILED, env_step, self.total_steps, message)
        print(f"ctoprl: run {self.run_dir} failed: {message}", flush=True)

    def stop(self, message: str, env_step: int) -> None:
        """Stopped by an evaluation hook (:mod:`ctoprl.training.hooks`): done, not failed."""
        self.active, self.outcome, self.message = False, RunState.STOPPED, message
        self.logger.status(RunState.STOPPED, env_step, self.total_steps, message,
                           last_eval=self.last_eval)

    def report_running(self, env_step: int, **extra: Any) -> None:
        if self.active:
            self.logger.status(RunState.RUNNING, env_step, self.total_steps,
                               last_eval=self.last_eval, **extra)

    def finish(self, state: str, message: str) -> None:
        """Write the final status and close the logs and envs. Only a finished run's
        errors propagate: a stopped or failed one reports them and goes on closing."""
        try:
            if self.active:
                self.logger.status(state, self.env_step, self.total_steps, message,
                                   last_eval=self.last_eval)
        except OSError as exc:
            if state == RunState.FINISHED:
                raise
            print(f"ctoprl: cannot write the status of {self.run_dir}: {exc}",
                  file=sys.stderr, flush=True)
        try:
            self.logger.close(state if self.active else self.outcome or state,
                              message if self.active else self.message)
        except OSError:
            if state == RunState.FINISHED:
                raise
        self.close_envs()

    def close_envs(self) -> None:
        self.env.close()
        for env in self.eval_envs:
            env.close()

    def result(self) -> dict[str, Any]:
        return {"run_dir": str(self.run_dir), "algo": self.options.algo,
                "seed": self.options.seed, "env": self.options.env.id,
                "final_eval": self.last_eval,
                "state": RunState.FINISHED if self.active else self.outcome or RunState.FAILED,
                "message": self.message}


def build_agent(config: TrainConfig, run_dir: Path) -> tuple[Agent, torch.Generator]:
    """An agent of ``config`` with its envs and random streams, and the generator that
    initialises its networks (every stream derives from its seed alone)."""
    seeds = agent_seeds(config.seed)
    init_gen = torch.Generator().manual_seed(seeds["init"])
    env = config_env(config)  # the config comes resolved (the trainer's resolve_at_start)
    eval_envs = [config_env(config) for _ in range(options_of(config).schedule.eval_episodes)]
    agent = Agent(config=config, run_dir=Path(run_dir), env=env, eval_envs=eval_envs,
                  scaler=ActionScaler(env.action_space),
                  controller=make_controller(config, np.random.default_rng(seeds["controller"])),
                  explore_rng=np.random.default_rng(seeds["explore"]),
                  update_gen=torch.Generator().manual_seed(seeds["update"]),
                  env_seed=seeds["env"])
    return agent, init_gen
