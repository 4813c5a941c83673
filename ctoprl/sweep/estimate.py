"""The sweep's estimate: a calibration that times the real pieces of a training step on
this machine, and a cost model that turns them into seconds per stack and wall time."""

from __future__ import annotations

import contextlib
import heapq
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..config import TrainConfig, cost_key, learner, parse_env_kwargs
from ..hardware import describe
from ..learners import import_plugins, plugin_modules
from ..learners.registry import CRITICS
from ..process.device import resolve_device
from ..runs.packing import StackJob
from ..runs.workers import one_line, worker_context
from ..training.builder import learner_spec, options_of
from ..training.envs import env_dims, make_env
from ..training.stack import Stack, make_stack
from .plan import Plan, order_jobs

STARTUP_S = 5.0  # per stack: a fresh interpreter, imports, envs (measured: 3-6 s)
CALIBRATION_S = 2.0  # timed updates per stack kind (after the compile)


@dataclass(frozen=True)
class CalibrationRates:
    """What the calibration measured for one stack kind: seconds per piece of a training
    step at a stack of ``n`` agents on ``threads`` threads, as the cost model uses them."""

    n: int                                  # the stack's agents the costs were timed at
    update_s: float                         # one update (and the next actions)
    add_s: float                            # one replay write of every agent
    act_s: float                            # one exploration action of every agent
    eval_act_s: float                       # one actor call of every evaluation episode
    env: dict[str, tuple[float, int]]       # env id -> (seconds per step, episode length)
    warm_s: float = 0.0                     # the first updates (the compile, when compiled)
    threads: int = 1
    compile: bool = False
    device: str = "cpu"
    kind: str = CRITICS[0]                  # the stack kind: "td3", "top", "sac", "top-sac"
    hardware: str = ""                      # the machine that measured (hardware.describe)


def _median_seconds(step: Callable[[], None], budget_s: float, least: int = 10,
                    most: int = 400, chunk_s: float = 0.05) -> float:
    """Seconds per call: the median over chunks of ~``chunk_s``, so that a burst of load
    from other processes moves the result less than a plain mean would."""
    chunks: list[float] = []
    calls, start = 0, time.perf_counter()
    while calls < least or (time.perf_counter() - start < budget_s and calls < most):
        t, m = time.perf_counter(), 0
        while m < 1 or (time.perf_counter() - t < chunk_s and m < 50):
            step()
            m += 1
        chunks.append((time.perf_counter() - t) / m)
        calls += m
    chunks.sort()
    return chunks[len(chunks) // 2]


def _env_seconds(env_id: str, kwargs: dict | None = None,
                 budget_s: float = 0.3) -> tuple[float, int, tuple[int, int]]:
    env = make_env(env_id, kwargs)
    dims = env_dims(env)
    env.reset(seed=0)
    env.action_space.seed(0)

    def step() -> None:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()

    dt = _median_seconds(step, budget_s, least=200, most=5000)
    length = int(getattr(env.spec, "max_episode_steps", None) or 1000)
    env.close()
    return dt, length, dims


def calibrate_kind(config: TrainConfig, n: int, threads: int, envs: list[str],
                   budget_s: float = CALIBRATION_S,
                   ready: Callable[[], None] | None = None) -> CalibrationRates:
    """Time the pieces of a training step for a stack of ``n`` agents of ``config``'s kind.

    Runs in a worker process (it sets torch's threads). Updates go through
    :meth:`Stack.update`, as in the training loop: replay sampling, smoothing noise, the
    (compiled) update, the next actions and the metrics' copy to the host. ``ready`` is
    called once the update is compiled and before anything is timed (several kinds
    calibrated at once wait there for each other, so that no compile runs beside a
    measurement).
    """
    torch.set_num_threads(threads)
    device = resolve_device(config.device)
    kwargs = parse_env_kwargs(config.env_kwargs)
    obs_dim, act_dim = max((_env_dims(e, kwargs) for e in envs), key=sum)
    gens = [torch.Generator().manual_seed(i) for i in range(n)]
    stack = make_stack(learner_spec(config, obs_dim, act_dim), gens, gens,
                  max(4 * config.batch_size, 2048), device, compile=config.compile)
    rng = np.random.default_rng(0)
    add_s = _fill_replay(stack, rng)
    betas, act_obs = torch.zeros(n), np.zeros((n, obs_dim), dtype=np.float32)

    family = options_of(config).family

    def one() -> None:
        stack.update(config.batch_size, family, betas, act_obs)

    t0 = time.perf_counter()
    for _ in range(2 * stack.actor_period(family)):  # with and without the actor
        one()
    warm_s = time.perf_counter() - t0
    if ready is not None:
        ready()
    env_cost = {e: _env_seconds(e, kwargs)[:2] for e in envs}
    update_s = _median_seconds(one, budget_s)
    return CalibrationRates(
        n=n, update_s=update_s, add_s=add_s, act_s=_act_seconds(stack, (n, obs_dim), rng),
        eval_act_s=_act_seconds(stack, (n, config.eval_episodes, obs_dim), rng),
        env=env_cost, warm_s=warm_s, threads=threads, compile=bool(config.compile),
        device=str(device), kind=learner(config.algo).stack_label, hardware=describe(device))


def _env_dims(env_id: str, kwargs: dict) -> tuple[int, int]:
    env = make_env(env_id, kwargs)
    dims = env_dims(env)
    env.close()
    return dims


def _fill_replay(stack: Stack, rng: np.random.Generator) -> float:
    """Fill the stack's replay with random transitions: seconds per add."""
    replay, n = stack.replay, stack.n
    t0 = time.perf_counter()
    for _ in range(replay.capacity):
        replay.add(rng.standard_normal((n, replay.obs_dim)).astype(np.float32),
                   rng.uniform(-1, 1, (n, replay.act_dim)).astype(np.float32),
                   rng.standard_normal(n).astype(np.float32),
                   rng.standard_normal((n, replay.obs_dim)).astype(np.float32),
                   np.zeros(n, dtype=np.float32))
    return (time.perf_counter() - t0) / replay.capacity


def _act_seconds(stack: Stack, shape: tuple[int, ...], rng: np.random.Generator) -> float:
    """Seconds per exploration action (an actor call and its noise) for obs of ``shape``."""
    obs = np.zeros(shape, dtype=np.float32)

    def call() -> None:
        a = stack.act(obs)
        np.clip(a + rng.normal(0, 0.1, a.shape), -1, 1)

    return _median_seconds(call, 0.2, least=20, most=2000)


def _calibrate_proc(conn, task: tuple, barrier, plugins: tuple = ()) -> None:
    import_plugins(plugins)  # the parent's learners of their own
    def ready() -> None:
        with contextlib.suppress(Exception):  # a broken barrier: measure anyway
            barrier.wait(timeout=900)

    try:
        result: tuple[str, Any] = ("ok", calibrate_kind(*task, ready=ready))
    except BaseException as exc:  # noqa: BLE001 - reported by the sweep as "no estimate"
        with contextlib.suppress(Exception):
            barrier.abort()
        result = ("error", one_line(exc))
    conn.send(result)
    conn.close()


def calibrate(jobs: list[StackJob], workers: int) -> dict[tuple, CalibrationRates]:
    """One measurement per stack kind (at its largest stack); up to ``workers`` kinds at
    once, in fresh processes that compile first and then are timed side by side."""
    kinds: dict[tuple, tuple[TrainConfig, int, int, set]] = {}
    for sj in jobs:
        c = sj.configs[0]
        key = cost_key(c, sj.threads)
        cfg, n, threads, envs = kinds.get(key, (c, 0, sj.threads, set()))
        envs.add(c.env)
        kinds[key] = (cfg, max(n, len(sj.configs)), threads, envs)
    tasks = [(cfg, n, threads, sorted(envs)) for cfg, n, threads, envs in kinds.values()]
    per_round = max(1, workers)
    results: list[CalibrationRates] = []
    for start in range(0, len(tasks), per_round):
        results += _calibration_round(tasks[start:start + per_round])
    return dict(zip(kinds, results))


def _calibration_round(batch: list[tuple]) -> list[CalibrationRates]:
    """Calibrate ``batch`` kinds at once, each in a fresh process (see calibrate): a
    worker's, forked from the preloaded forkserver, so that it does not import torch and
    the training loop again (a spawned one did, ~3 CPU-s each)."""
    ctx = worker_context()
    barrier = ctx.Barrier(len(batch))
    running, results = [], []
    try:
        for task in batch:
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_calibrate_proc,
                               args=(send, task, barrier, plugin_modules()),
                               name="ctoprl-calibrate")
            proc.start()
            send.close()
            running.append((proc, recv))
        for proc, recv in running:
            try:
                kind, value = recv.recv()
            except EOFError:
                proc.join()
                kind, value = "error", f"calibration process exited ({proc.exitcode})"
            if kind != "ok":
                raise RuntimeError(value)
            results.append(value)
    finally:
        for proc, recv in running:
            proc.join(timeout=10)
            if proc.is_alive():  # only after an error: a process still compiling
                proc.kill()
                proc.join()
            recv.close()
    return results


def _evals_between(start: int, total: int, every: int) -> int:
    """Evaluations at env steps in (start, total]: every ``every`` and at the end."""
    return total // every - start // every + (1 if total % every else 0)


def job_seconds(config: TrainConfig, n: int, rates: CalibrationRates, start: int = 0) -> float:
    """Seconds to train a stack of ``n`` agents from env step ``start`` to the end.

    Per env step: ``n`` env steps and a replay write; from ``learning_starts`` on one
    update (which also computes the next actions); an actor call on the policy steps
    (from ``random_steps`` on) that no update precedes. Per evaluation: ``eval_episodes``
    episodes per agent of the env's full length (an upper bound: early episodes end
    sooner). Update and actor costs are measured at a stack of ``rates.n`` agents and
    scaled per agent. Plus the start of the worker and, when compiled, the compile.
    """
    c = config
    total = c.total_steps
    if start >= total:
        return 0.0
    env_s, length = rates.env[c.env]
    scale = n / rates.n
    steps = total - start
    n_act = max(0, min(total, c.learning_starts) - max(start, c.random_steps))
    n_upd = max(0, total - max(start, c.learning_starts - 1, 0))
    n_eval = _evals_between(start, total, c.eval_every)
    seconds = (steps * (n * env_s + rates.add_s)
               + n_act * rates.act_s * scale
               + n_upd * rates.update_s * scale
               + n_eval * length * (rates.eval_act_s * scale + n * c.eval_episodes * env_s))
    if n_upd and c.compile:
        seconds += rates.warm_s
    return seconds + STARTUP_S


def estimate(plan: Plan, calibration: dict[tuple, CalibrationRates]) -> None:
    for sj in plan.jobs:
        c = sj.configs[0]
        rates = calibration[cost_key(c, sj.threads)]
        sj.estimate_s = job_seconds(c, len(sj.configs), rates, sj.step)
    plan.jobs = order_jobs(plan.jobs)
    plan.calibration = calibration
    plan.estimate_s = makespan([j.estimate_s or 0.0 for j in plan.jobs], plan.workers)


def makespan(durations: Sequence[float], workers: int) -> float:
    """Wall time of list scheduling in the given order on ``workers`` identical workers."""
    free = [0.0] * max(1, workers)
    for d in durations:
        t = heapq.heappop(free)
        heapq.heappush(free, t + d)
    return max(free) if durations else 0.0
