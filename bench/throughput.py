"""Training throughput of the real loop, side by side with SBX's TD3 and SAC.

Measures env-steps/s after learning starts for the whole training loop (env
stepping, action selection, replay sampling, the compiled update, logging),
not the update alone. Every case runs in this one invocation, so the ratios
compare like with like on the same machine at the same moment.

    python bench/throughput.py --quick          # both families' cases, short budgets
    python bench/throughput.py --quick --family sac   # the SAC family's cases alone
    python bench/throughput.py --precision f32  # the default precision
    python bench/throughput.py --profile        # where an update's time goes

The cases are those of the speed goals. The TD3 family: TD3 on Hopper-v5, TOP-TD3 (and
cTOP) alone on HalfCheetah-v5, and 5 cTOP + 5 TOP-TD3 on HalfCheetah-v5, against SBX's TD3
on Hopper-v5. The SAC family: SAC on Hopper-v5, TOP-SAC alone on HalfCheetah-v5, and 5
cTOP-SAC + 5 TOP-SAC on HalfCheetah-v5, against SBX's SAC on Hopper-v5 with our SAC's
networks and hyper-parameters (bench/sbx_peers.py). ``make bench-setup`` installs SBX
from bench/constraints.txt. Beside GFLOP/s against the measured matmul ceiling, each case
shows the memory traffic its optimizer steps need at the least against the measured
streaming bandwidth.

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

from sbx_peers import sbx_sac_rate, sbx_td3_rate  # noqa: E402  (bench/, beside this file)

from ctoprl.algo.families import is_sac  # noqa: E402
from ctoprl.algo.learner import init_agent_state, make_update_fn  # noqa: E402
from ctoprl.algo.networks import MLPLayout  # noqa: E402
from ctoprl.algo.sac import init_sac_state, make_sac_update_fn  # noqa: E402
from ctoprl.config import ConfigError, TrainConfig, parse_sizes  # noqa: E402
from ctoprl.hardware import describe  # noqa: E402
from ctoprl.learners import learner  # noqa: E402
from ctoprl.process.device import check_precision  # noqa: E402
from ctoprl.runs.executor import run_jobs  # noqa: E402
from ctoprl.runs.packing import StackJob  # noqa: E402
from ctoprl.training.builder import learner_spec  # noqa: E402
from ctoprl.training.envs import env_dims, make_env  # noqa: E402

WARMUP = 1000  # random steps == learning_starts: updates from step 1000 on


def cpu_description() -> str:
    """The CPU's model name and the vector units that set the ceilings (Linux), e.g.
    ``AMD EPYC (AVX2+FMA; no AVX-512, no AMX)``: figures are only comparable within one
    hardware class."""
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
    except OSError:
        return torch.backends.cpu.get_cpu_capability()
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines()
                  if line.startswith("model name")), "unknown CPU")
    flags = set(next((line.split(":", 1)[1].split() for line in info.splitlines()
                      if line.startswith("flags")), []))
    units = [name for name, flag in (("AVX2", "avx2"), ("FMA", "fma"), ("AVX-512", "avx512f"),
                                     ("AMX", "amx_tile")) if flag in flags]
    missing = [name for name in ("AVX-512", "AMX") if name not in units]
    return f"{model} ({'+'.join(units) or 'no AVX2'}" + (
        f"; no {', no '.join(missing)})" if missing else ")")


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


def bandwidth_ceiling(threads: int) -> float:
    """Best GB/s of a streaming update over arrays far larger than the caches (a = a + s*b,
    the access pattern of Adam and the target averaging: two reads and one write)."""
    torch.set_num_threads(threads)
    a, b = torch.zeros(16 * 2**20), torch.ones(16 * 2**20)  # 64 MiB each
    best = float("inf")
    for _ in range(8):
        t = time.perf_counter()
        a.add_(b, alpha=0.5)
        best = min(best, time.perf_counter() - t)
    return 3 * 4 * a.numel() / best / 1e9


def update_shape(config: TrainConfig, obs_dim: int, act_dim: int) -> tuple:
    """(actor sizes, critic sizes, policy delay, target actor?) of one agent's update. A
    SAC-family actor's head gives a mean and a log_std per action dimension; SAC steps its
    actor every update and has no target actor."""
    c = config.resolved()
    sac = learner(c.algo).family == "sac"
    n_out = c.n_quantiles if c.is_top else 1
    actor = (obs_dim, *parse_sizes(c.actor_hidden), (2 if sac else 1) * act_dim)
    critic = (obs_dim + act_dim, *parse_sizes(c.critic_hidden), n_out)
    return actor, critic, 1 if sac else c.policy_delay, not sac


def optimizer_bytes(config: TrainConfig, obs_dim: int, act_dim: int) -> float:
    """Bytes that Adam and the target averaging must stream per update (per agent), at the
    least: Adam reads a parameter, its gradient and both moments and writes three (28 B
    per f32 parameter); the averaging reads a target and its parameter and writes the
    target (12 B). The critics step every update, the actor and all targets every
    ``policy_delay``-th (SAC: every update, and no target actor)."""
    actor_sizes, critic_sizes, delay, target_actor = update_shape(config, obs_dim, act_dim)
    actor = MLPLayout(actor_sizes).n_params
    critics = 2 * MLPLayout(critic_sizes).n_params
    targets = critics + (actor if target_actor else 0)
    return 28.0 * critics + (28.0 * actor + 12.0 * targets) / delay


def mlp_flops(sizes: tuple[int, ...], batch: int) -> float:
    return 2.0 * batch * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def update_flops(config: TrainConfig, obs_dim: int, act_dim: int) -> float:
    """Matmul FLOPs of one update (per agent), averaged over the policy delay.

    Critic step: (target) actor forward on s', two target critics forward, two critics
    forward + backward (backward ~ 2x forward). Actor step (every policy_delay-th; SAC:
    every update): actor forward + backward, two critics forward + input-gradient
    backward. SAC's actor forward on s for the temperature is the actor step's own.
    """
    actor_sizes, critic_sizes, delay, _ = update_shape(config, obs_dim, act_dim)
    batch = config.resolved().batch_size
    actor, critic = mlp_flops(actor_sizes, batch), mlp_flops(critic_sizes, batch)
    critic_step = actor + 2 * critic + 2 * 3 * critic
    actor_step = 3 * actor + 2 * 2 * critic
    return critic_step + actor_step / delay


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


def profiled_update(spec, n_agents: int, batch_size: int, compile_options: dict):
    """``(state, step)``: fresh agents of ``spec`` and ``step(state, i)``, one compiled
    update on fixed random inputs (the TD3 family's actor every second step, SAC's every
    step)."""
    n, b, obs_dim, act_dim = n_agents, batch_size, spec.obs_dim, spec.act_dim
    gens = [torch.Generator().manual_seed(i) for i in range(n)]
    batch = {"obs": torch.randn(n, b, obs_dim), "action": torch.rand(n, b, act_dim),
             "reward": torch.randn(n, b), "next_obs": torch.randn(n, b, obs_dim),
             "terminated": torch.zeros(n, b)}
    beta, act_obs = torch.zeros(n), torch.randn(n, obs_dim)
    if is_sac(spec):
        update = make_sac_update_fn(spec, compile=True, compile_options=compile_options)
        noise = torch.randn(n, 2, b, act_dim)
        return init_sac_state(spec, gens), lambda s, i: update(s, batch, beta, noise, act_obs)
    update = make_update_fn(spec, compile=True, compile_options=compile_options)
    noise = torch.randn(n, b, act_dim)
    return (init_agent_state(spec, gens),
            lambda s, i: update(s, batch, beta, noise, i % 2 == 1, act_obs))


def profile_update(config: TrainConfig, n_agents: int, steps: int = 60) -> str:
    """Where a compiled update's time goes, by kind of work, from torch.profiler.

    Compiled without inductor's C++ wrapper (whose kernel calls the profiler cannot see)
    and with inductor's per-kernel profiling on, so its self time is a little higher
    than in training."""
    import collections

    import torch._inductor.config as inductor_config
    from torch.profiler import ProfilerActivity, profile

    c = config.resolved()
    env = make_env(c.env)
    obs_dim, act_dim = env_dims(env)
    env.close()
    spec = learner_spec(c, obs_dim, act_dim)
    with inductor_config.patch({"cpp.enable_kernel_profile": True}):
        state, step = profiled_update(spec, n_agents, c.batch_size, {"cpp_wrapper": False})
        for i in range(4):
            state, _ = step(state, i)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(steps):
            state, _ = step(state, i)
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
        else:
            parts["other"] += us
    total = sum(parts.values())
    every = ("each with an actor step" if is_sac(spec)
             else "average of critic-only and actor steps")
    lines = [f"{total / 1e3:.2f} ms per update ({every})"]
    lines += [f"  {name:34s} {us / 1e3:6.2f} ms  {100 * us / total:5.1f}%"
              for name, us in parts.most_common()]
    lines.append("  largest fused kernels (ms per update; Adam: 'lerp', quantile grid: 'abs'"
                 "/'clamp' with 'lt'):")
    lines += [f"    {us / 1e3:6.3f}  {name[:90]}" for us, name in sorted(kernels)[::-1][:6]]
    return "\n".join(lines)


# The cases of each family: solo learners (and their envs), the 10-agent group's two learners
# (5 seeds each, HalfCheetah-v5), the goals in units of the family's SBX peer, which runs on
# Hopper-v5. TD3 family (issue 12: the TOP reference ran at 0.19x SBX on the development
# machine, so 10x and 12x the TOP reference read 1.9x and 2.25x SBX); SAC family: issue 25.
FAMILIES = {
    "td3": {"solo": {"td3": "Hopper-v5", "top-td3": "HalfCheetah-v5", "ctop": "HalfCheetah-v5"},
            "group": ("group", "ctop", "top-td3"), "default": "td3,top-td3,ctop,group",
            "peer": "SBX TD3 Hopper-v5 (JAX, same nets)",
            "goals": {"td3 Hopper-v5": 3.0, "top-td3 HalfCheetah-v5": 1.9,
                      "5 ctop + 5 top-td3": 2.25}},
    "sac": {"solo": {"sac": "Hopper-v5", "top-sac": "HalfCheetah-v5",
                     "ctop-sac": "HalfCheetah-v5"},
            "group": ("sac-group", "ctop-sac", "top-sac"), "default": "sac,top-sac,sac-group",
            "peer": "SBX SAC Hopper-v5 (JAX, same nets + hyper-params)",
            "goals": {"sac Hopper-v5": 1.5, "top-sac HalfCheetah-v5": 1.0,
                      "5 ctop-sac + 5 top-sac": 2.0}},
}
PEER_RATES = {"td3": sbx_td3_rate, "sac": sbx_sac_rate}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="short budgets (4,000 steps a solo case, 3,000 a group agent)")
    parser.add_argument("--precision", default="bf16", choices=("f32", "bf16"))
    parser.add_argument("--allow-slow-bf16", action="store_true",
                        help="measure bf16 where it is emulated (no AMX or AVX512-BF16: "
                             "~45x slower than f32); else such a run is refused")
    parser.add_argument("--steps", type=int, default=None, help="measured steps per case")
    parser.add_argument("--family", default="td3,sac",
                        help="the families whose default cases run: td3, sac or td3,sac")
    parser.add_argument("--cases", default=None,
                        help="which cases (default: the families' own): td3 (Hopper-v5), "
                             "top-td3, ctop (HalfCheetah-v5), group (5 ctop + 5 top-td3); "
                             "sac (Hopper-v5), top-sac, ctop-sac (HalfCheetah-v5), sac-group "
                             "(5 ctop-sac + 5 top-sac); none")
    parser.add_argument("--group-processes", default=None,
                        help="process counts tried for each 10-agent group "
                             "(default 1,2; --quick: 2, the default plan on 2 cores)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads of a solo agent (default: all cores)")
    parser.add_argument("--no-sbx", action="store_true", help="skip SBX")
    parser.add_argument("--profile", action="store_true", help="print the update's profile")
    args = parser.parse_args()
    families = args.family.split(",")
    if unknown := [f for f in families if f not in FAMILIES]:
        parser.error(f"--family: unknown {', '.join(unknown)} (td3, sac)")
    args.cases = (args.cases or ",".join(FAMILIES[f]["default"] for f in families)).split(",")
    return args


def measured_steps(args: argparse.Namespace) -> int:
    """Env steps measured per case after the warm-up."""
    return args.steps or (3000 if args.quick else 6000)


def run_cases(args: argparse.Namespace, cores: int) -> list[dict]:
    """Every case asked for, family by family (its solo learners, then its group)."""
    threads = args.threads or cores
    measured = measured_steps(args)
    group_measured = max(2000, measured // 2) if args.quick else measured
    group_processes = args.group_processes or ("2" if args.quick else "1,2")
    results = []
    with tempfile.TemporaryDirectory(prefix="ctoprl-bench-") as tmp:
        root = Path(tmp)
        for family, spec in FAMILIES.items():
            for algo, env in spec["solo"].items():
                if algo in args.cases:
                    results.append(run_case(f"{algo} {env}", [bench_config(args, algo, env)],
                                            1, root, threads) | {"family": family})
                    print(f"  done: {results[-1]['name']}", flush=True)
            case, first, second = spec["group"]
            if case not in args.cases:
                continue
            group = [bench_config(args, a, "HalfCheetah-v5", s, group_measured)
                     for a in (first, second) for s in range(5)]
            for procs in (int(p) for p in group_processes.split(",")):
                name = f"5 {first} + 5 {second} HalfCheetah-v5 ({procs} proc)"
                results.append(run_case(name, [replace(c) for c in group], procs, root, cores)
                               | {"family": family})
                print(f"  done: {results[-1]['name']}", flush=True)
    return results


def peer_rates(args: argparse.Namespace, results: list[dict]) -> dict[str, float | None]:
    """Each measured family's SBX peer on Hopper-v5 (None: not installed, or --no-sbx)."""
    families = [f for f in FAMILIES if any(r["family"] == f for r in results)]
    if args.no_sbx:
        return dict.fromkeys(families)
    rates = {}
    for family in families:
        rates[family] = PEER_RATES[family]("Hopper-v5", WARMUP, measured_steps(args))
        print(f"  done: {FAMILIES[family]['peer']}", flush=True)
    return rates


def bench_config(args: argparse.Namespace, algo: str, env: str, seed: int = 0,
                 steps: int | None = None) -> TrainConfig:
    steps = steps or measured_steps(args)
    return TrainConfig(algo=algo, env=env, seed=seed, total_steps=WARMUP + steps,
                       random_steps=WARMUP, learning_starts=WARMUP, eval_every=10**9,
                       eval_episodes=1, log_every=1000, precision=args.precision,
                       compile=True, allow_slow_bf16=args.allow_slow_bf16)


def print_table(results: list[dict], peers: dict[str, float | None], precision: str,
                cores: int, threads: int, sbx_skipped: bool = False) -> None:
    ceiling, bandwidth = matmul_ceiling(precision, cores), bandwidth_ceiling(cores)
    print(f"\nctoprl throughput, precision {precision}, {cores} cores "
          f"(solo agents: {threads} thread(s)), torch {torch.__version__}; ceilings: matmul "
          f"{ceiling:.0f} GFLOP/s, memory {bandwidth:.1f} GB/s; {describe('cpu')}")
    print(f"{'case':50s} {'agent-steps/s':>13s} {'GFLOP/s':>8s} {'% ceil':>7s} "
          f"{'opt GB/s':>8s} {'% ceil':>7s} {'vs SBX':>7s}")
    for r in results:
        c = r["config"]
        env = make_env(c.env)
        obs_dim, act_dim = env_dims(env)
        env.close()
        rate, sbx = r["agent_steps_per_s"], peers.get(r["family"])
        gflops = rate * update_flops(c, obs_dim, act_dim) / 1e9
        gbytes = rate * optimizer_bytes(c, obs_dim, act_dim) / 1e9
        ratio = f"{rate / sbx:.2f}x" if sbx else ""
        print(f"{r['name']:50s} {rate:13.1f} {gflops:8.1f} {100 * gflops / ceiling:6.1f}% "
              f"{gbytes:8.2f} {100 * gbytes / bandwidth:6.1f}% {ratio:>7s}")
    for family, sbx in peers.items():
        if sbx is not None:
            print(f"{FAMILIES[family]['peer']:50s} {sbx:13.1f}")
    if peers and sbx_skipped:
        print("SBX skipped (--no-sbx): no side-by-side ratio")
    elif peers and None in peers.values():
        print("SBX not installed (`make bench-setup`): no side-by-side ratio")
    print("  (vs SBX: against the family's peer, SBX TD3 or SBX SAC; opt GB/s: the bytes "
          "Adam and the target averaging stream at the least)")


def print_goals(results: list[dict], peers: dict[str, float | None]) -> None:
    print("\ngoals (side by side with SBX in this invocation):")
    for r in results:
        goals = FAMILIES[r["family"]]["goals"]
        goal = next((g for prefix, g in goals.items() if r["name"].startswith(prefix)), None)
        if goal is None:
            continue
        rate, sbx = r["agent_steps_per_s"], peers.get(r["family"])
        peer = "SBX " + r["family"].upper()
        if sbx is None:
            print(f"  {r['name']:50s} {rate:8.1f}  no {peer}: not judged")
            continue
        verdict = "met" if rate >= goal * sbx else "NOT met"
        print(f"  {r['name']:50s} {rate / sbx:5.2f}x {peer}, goal >= {goal:.2f}x  {verdict}")


def main() -> None:
    args = parse_args()
    try:  # bf16 where it is emulated: one line, as `ctoprl train` says it
        check_precision([bench_config(args, "td3", "Hopper-v5")])
    except ConfigError as exc:
        print(f"throughput.py: error: {exc}", file=sys.stderr)
        sys.exit(2)
    cores = os.cpu_count() or 1
    results = run_cases(args, cores)
    peers = peer_rates(args, results)
    print_table(results, peers, args.precision, cores, args.threads or cores, args.no_sbx)
    print_goals(results, peers)
    if args.profile:
        print(f"\nprofile of one cTOP update (compiled, 1 agent, HalfCheetah shapes; "
              f"CPU: {cpu_description()}):")
        print(profile_update(bench_config(args, "ctop", "HalfCheetah-v5"), 1))
        if "td3" in args.cases:
            print("\nprofile of one TD3 update (compiled, 1 agent, Hopper shapes):")
            print(profile_update(bench_config(args, "td3", "Hopper-v5"), 1))
        if "top-sac" in args.cases:
            print("\nprofile of one TOP-SAC update (compiled, 1 agent, HalfCheetah shapes):")
            print(profile_update(bench_config(args, "top-sac", "HalfCheetah-v5"), 1))
        if "sac" in args.cases:
            print("\nprofile of one SAC update (compiled, 1 agent, Hopper shapes):")
            print(profile_update(bench_config(args, "sac", "Hopper-v5"), 1))


if __name__ == "__main__":
    main()
