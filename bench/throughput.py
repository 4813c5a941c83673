"""Training throughput of the real loop, side by side with SBX's TD3.

Measures env-steps/s after learning starts for the whole training loop (env
stepping, action selection, replay sampling, the compiled update, logging),
not the update alone. Every case runs in this one invocation, so the ratios
compare like with like on the same machine at the same moment.

    python bench/throughput.py --quick          # < 5 minutes on 2 cores
    python bench/throughput.py --precision f32  # the default precision
    python bench/throughput.py --profile        # where an update's time goes

Rates come from each run's train.csv (``steps_per_s`` per agent, every 1,000
steps), dropping the first two intervals, which hold the compiles.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctoprl.config import TrainConfig, parse_sizes  # noqa: E402
from ctoprl.runs.packing import StackJob  # noqa: E402
from ctoprl.runs.workers import run_jobs  # noqa: E402
from ctoprl.training.envs import env_dims, make_env  # noqa: E402

WARMUP = 1000  # random steps == learning_starts: updates from step 1000 on


def matmul_ceiling(precision: str, threads: int) -> float:
    """Best GFLOP/s of the products our layers make: a 256x256 by 256x256 matmul, and
    batched (bmm) stacks of 2 and 10 of them (two critics; a group's critics)."""
    torch.set_num_threads(threads)
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    best_gflops = 0.0
    for n in (0, 2, 10):  # 0: a plain 2-D matmul
        shape = (256, 256) if n == 0 else (n, 256, 256)
        a, b = torch.randn(shape, dtype=dtype), torch.randn(shape, dtype=dtype)
        op = torch.mm if n == 0 else torch.bmm

        def product(op=op, a=a, b=b) -> torch.Tensor:
            return op(a, b)

        for _ in range(20):
            product()
        best = float("inf")
        reps = 200 if n <= 2 else 40
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(reps):
                product()
            best = min(best, (time.perf_counter() - t) / reps)
        best_gflops = max(best_gflops, 2 * max(n, 1) * 256**3 / best / 1e9)
    return best_gflops


def mlp_flops(sizes: tuple[int, ...], batch: int) -> float:
    return 2.0 * batch * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def update_flops(config: TrainConfig, obs_dim: int, act_dim: int) -> float:
    """Matmul FLOPs of one update (per agent), averaged over the policy delay.

    Critic step: target actor forward, two target critics forward, two critics
    forward + backward (backward ~ 2x forward). Actor step (every policy_delay-th):
    actor forward + backward, two critics forward + input-gradient backward.
    """
    c = config.resolved()
    n_out = c.n_quantiles if c.is_top else 1
    actor = mlp_flops((obs_dim, *parse_sizes(c.actor_hidden), act_dim), c.batch_size)
    critic = mlp_flops((obs_dim + act_dim, *parse_sizes(c.critic_hidden), n_out), c.batch_size)
    critic_step = actor + 2 * critic + 2 * 3 * critic
    actor_step = 3 * actor + 2 * 2 * critic
    return critic_step + actor_step / c.policy_delay


def read_rates(run_dir: Path) -> list[float]:
    with open(run_dir / "train.csv", newline="") as f:
        return [float(r["steps_per_s"]) for r in csv.DictReader(f)]


def run_case(name: str, configs: list[TrainConfig], processes: int, root: Path,
             threads: int) -> dict:
    """Train the agents for a short budget and read each agent's steady rate."""
    dirs = [root / name / f"{c.algo}_{c.seed}" for c in configs]
    if processes > 1:
        jobs = [StackJob(configs[p::processes], dirs[p::processes], max(1, threads // processes))
                for p in range(processes)]
    else:
        jobs = [StackJob(configs, dirs, threads)]
    t = time.perf_counter()
    run_jobs(jobs, processes=processes, progress=False, overwrite=True)
    wall = time.perf_counter() - t
    per_agent = []
    for d in dirs:
        # The first update compiles the critic graph, the second the actor graph: the
        # first two train.csv intervals hold them.
        rates = read_rates(d)[2:]
        per_agent.append(sum(rates) / len(rates) if rates else float("nan"))
    return {"name": name, "agents": len(configs), "processes": processes,
            "agent_steps_per_s": sum(per_agent), "per_agent": per_agent, "wall_s": wall,
            "config": configs[0]}


def sbx_td3_rate(env_id: str, measure_steps: int) -> float | None:
    """SBX TD3 (JAX) with the same 256-256 nets and batch 256, after learning starts."""
    try:
        from sbx import TD3
    except ImportError:
        return None
    import gymnasium as gym

    env = gym.make(env_id)
    model = TD3("MlpPolicy", env, learning_starts=WARMUP, batch_size=256, train_freq=1,
                gradient_steps=1, policy_kwargs={"net_arch": [256, 256]}, seed=0, verbose=0)
    model.learn(WARMUP + 500)  # includes the jit compile
    t = time.perf_counter()
    model.learn(measure_steps, reset_num_timesteps=False)
    return measure_steps / (time.perf_counter() - t)


def profile_update(config: TrainConfig, n_agents: int, steps: int = 60) -> str:
    """Where a compiled update's time goes, by kind of work, from torch.profiler.

    Compiled without inductor's C++ wrapper (whose kernel calls the profiler cannot see)
    and with inductor's per-kernel profiling on, so its self time is a little higher
    than in training."""
    import collections

    import torch._inductor.config as inductor_config
    from torch.profiler import ProfilerActivity, profile

    from ctoprl.algo.learner import init_agent_state, make_update_fn
    from ctoprl.training.builder import learner_spec

    c = config.resolved()
    env = make_env(c.env)
    obs_dim, act_dim = env_dims(env)
    env.close()
    spec = learner_spec(c, obs_dim, act_dim)
    state = init_agent_state(spec, [torch.Generator().manual_seed(i) for i in range(n_agents)])
    b = c.batch_size
    batch = {"obs": torch.randn(n_agents, b, obs_dim), "action": torch.rand(n_agents, b, act_dim),
             "reward": torch.randn(n_agents, b), "next_obs": torch.randn(n_agents, b, obs_dim),
             "terminated": torch.zeros(n_agents, b)}
    beta, noise = torch.zeros(n_agents), torch.randn(n_agents, b, act_dim)
    act_obs = torch.randn(n_agents, obs_dim)
    with inductor_config.patch({"cpp.enable_kernel_profile": True}):
        update = make_update_fn(spec, compile=True, compile_options={"cpp_wrapper": False})
        for i in range(4):
            state, _ = update(state, batch, beta, noise, i % 2 == 1, act_obs)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(steps):
            state, _ = update(state, batch, beta, noise, i % 2 == 1, act_obs)
    parts: collections.Counter = collections.Counter()
    kernels = []
    for event in prof.key_averages():
        us = event.self_cpu_time_total / steps
        if event.key in ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm"):
            parts["batched matmuls (oneDNN)"] += us
        elif event.key.startswith("graph_"):
            parts["inductor's fused kernels"] += us
            kernels.append((us, event.key))
        elif "CompiledFxGraph" in event.key:
            parts["kernel launches (Python wrapper)"] += us
        elif "Cache Lookup" in event.key:
            parts["dynamo guard checks"] += us
        else:
            parts["other"] += us
    total = sum(parts.values())
    lines = [f"{total / 1e3:.2f} ms per update (average of critic-only and actor steps)"]
    lines += [f"  {name:34s} {us / 1e3:6.2f} ms  {100 * us / total:5.1f}%"
              for name, us in parts.most_common()]
    lines.append("  largest fused kernels (ms per update; Adam: 'lerp', quantile grid: 'abs'"
                 "/'clamp' with 'lt'):")
    lines += [f"    {us / 1e3:6.3f}  {name[:90]}" for us, name in sorted(kernels)[::-1][:6]]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short budgets (< 5 minutes)")
    parser.add_argument("--precision", default="bf16", choices=("f32", "bf16"))
    parser.add_argument("--steps", type=int, default=None, help="measured steps per case")
    parser.add_argument("--cases", default="td3,top-td3,ctop,group",
                        help="which cases: td3, top-td3, ctop, group, sbx")
    parser.add_argument("--group-processes", default=None,
                        help="process counts tried for the 10-agent group "
                             "(default 1,2; --quick: 2, the default plan on 2 cores)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads of a solo agent (default: all cores)")
    parser.add_argument("--no-sbx", action="store_true", help="skip SBX")
    parser.add_argument("--profile", action="store_true", help="print the update's profile")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    threads = args.threads or cores
    measured = args.steps or (3000 if args.quick else 6000)
    group_measured = max(2000, measured // 2) if args.quick else measured
    cases = args.cases.split(",")
    group_processes = args.group_processes or ("2" if args.quick else "1,2")

    def cfg(algo: str, env: str, seed: int = 0, steps: int = measured) -> TrainConfig:
        return TrainConfig(algo=algo, env=env, seed=seed, total_steps=WARMUP + steps,
                           random_steps=WARMUP, learning_starts=WARMUP, eval_every=10**9,
                           eval_episodes=1, log_every=1000, precision=args.precision,
                           compile=True)

    results = []
    with tempfile.TemporaryDirectory(prefix="ctoprl-bench-") as tmp:
        root = Path(tmp)
        for algo in ("td3", "top-td3", "ctop"):
            if algo in cases:
                results.append(run_case(f"{algo} Hopper-v5", [cfg(algo, "Hopper-v5")], 1,
                                        root, threads))
                print(f"  done: {results[-1]['name']}", flush=True)
        if "group" in cases:
            group = [cfg(a, "HalfCheetah-v5", s, group_measured)
                     for a in ("ctop", "top-td3") for s in range(5)]
            for procs in (int(p) for p in group_processes.split(",")):
                results.append(run_case(f"5 ctop + 5 top-td3 HalfCheetah-v5 ({procs} proc)",
                                        [replace(c) for c in group], procs, root, cores))
                print(f"  done: {results[-1]['name']}", flush=True)
    sbx = None if args.no_sbx else sbx_td3_rate("Hopper-v5", measured)

    ceiling = matmul_ceiling(args.precision, cores)
    print(f"\nctoprl throughput, precision {args.precision}, {cores} cores "
          f"(solo agents: {threads} thread(s)), "
          f"torch {torch.__version__}; matmul ceiling {ceiling:.0f} GFLOP/s")
    print(f"{'case':48s} {'agent-steps/s':>13s} {'GFLOP/s':>8s} {'% ceil':>7s} {'vs SBX':>7s}")
    for r in results:
        c = r["config"]
        env = make_env(c.env)
        obs_dim, act_dim = env_dims(env)
        env.close()
        gflops = r["agent_steps_per_s"] * update_flops(c, obs_dim, act_dim) / 1e9
        ratio = f"{r['agent_steps_per_s'] / sbx:.2f}x" if sbx and c.algo == "td3" else ""
        print(f"{r['name']:48s} {r['agent_steps_per_s']:13.1f} {gflops:8.1f} "
              f"{100 * gflops / ceiling:6.1f}% {ratio:>7s}")
    if sbx is not None:
        print(f"{'SBX TD3 Hopper-v5 (JAX, same nets)':48s} {sbx:13.1f}")
    else:
        print("SBX not installed (pip install 'ctoprl[bench]'): no side-by-side ratio")
    targets = {"td3 Hopper-v5": ("TD3 >= 3x SBX", lambda v: sbx and v >= 3 * sbx),
               "top-td3 Hopper-v5": ("TOP-TD3 >= 200", lambda v: v >= 200),
               "ctop Hopper-v5": ("cTOP >= 200", lambda v: v >= 200)}
    print("\ntargets:")
    for r in results:
        name = r["name"]
        if name in targets:
            label, ok = targets[name]
            print(f"  {label:28s} {r['agent_steps_per_s']:8.1f}  "
                  f"{'met' if ok(r['agent_steps_per_s']) else 'NOT met'}")
        elif name.startswith("5 ctop"):
            v = r["agent_steps_per_s"]
            print(f"  {'10-agent group >= 400':28s} {v:8.1f}  {'met' if v >= 400 else 'NOT met'}"
                  f"  ({name})")
    if args.profile:
        print("\nprofile of one cTOP update (compiled, 1 agent, HalfCheetah shapes):")
        print(profile_update(cfg("ctop", "HalfCheetah-v5"), 1))


if __name__ == "__main__":
    main()
