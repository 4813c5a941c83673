"""The update compiled directly by inductor against the same update through torch.compile.

Both are built in this one process from the same spec and timed in alternating rounds
(median of the rounds), on random minibatches of the shapes of a real run, and their
states after the warm-up updates are compared bit for bit:

    python bench/compile_ab.py                       # bf16, 2-core defaults
    python bench/compile_ab.py --precision f32 --threads 1
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctoprl.algo.learner import (  # noqa: E402
    STATE_PARAM_KEYS,
    LearnerSpec,
    init_agent_state,
    make_update_fn,
)

# (name, kind, obs_dim, act_dim, hidden, agents): TD3 on Hopper-v5, TOP on HalfCheetah-v5
# (3 x 256, as the TOP reference) alone and as a stack of 5.
CASES = [("td3 Hopper-v5", "td3", 11, 3, (256, 256), 1),
         ("top HalfCheetah-v5", "top", 17, 6, (256, 256, 256), 1),
         ("top HalfCheetah-v5, stack of 5", "top", 17, 6, (256, 256, 256), 5)]
COMPILERS = ("torch.compile", "direct")


def make_inputs(obs_dim: int, act_dim: int, n: int, batch: int = 256) -> tuple:
    g = torch.Generator().manual_seed(0)
    data = {"obs": torch.randn(n, batch, obs_dim, generator=g),
            "action": torch.rand(n, batch, act_dim, generator=g) * 2 - 1,
            "reward": torch.randn(n, batch, generator=g),
            "next_obs": torch.randn(n, batch, obs_dim, generator=g),
            "terminated": torch.zeros(n, batch)}
    return (data, torch.zeros(n), torch.randn(n, batch, act_dim, generator=g),
            torch.randn(n, obs_dim, generator=g))


def case_spec(case: tuple, precision: str) -> LearnerSpec:
    """The learner of a case: the SPEC's hyper-parameters, its shapes and precision."""
    _, kind, obs_dim, act_dim, hidden, _ = case
    return LearnerSpec(kind=kind, obs_dim=obs_dim, act_dim=act_dim, actor_hidden=hidden,
                       critic_hidden=hidden, n_quantiles=50, gamma=0.99, tau=0.005,
                       actor_lr=3e-4, critic_lr=3e-4, target_noise=0.2, target_noise_clip=0.5,
                       kappa=1.0, sigma_eps=1e-4, precision=precision)


def compare(case: tuple, precision: str, rounds: int) -> str:
    name, kind, obs_dim, act_dim, hidden, n = case
    spec = case_spec(case, precision)
    batch, beta, noise, act_obs = make_inputs(obs_dim, act_dim, n)
    entries = {}
    for compiler in COMPILERS:
        update = make_update_fn(spec, compile=True, compiler=compiler)
        state = init_agent_state(spec, [torch.Generator().manual_seed(i) for i in range(n)])
        for i in range(4):  # compiles both graphs
            state, _ = update(state, batch, beta, noise, i % 2 == 1, act_obs)
        entries[compiler] = [update, state]
    same = all(torch.equal(entries["direct"][1][k], entries["torch.compile"][1][k])
               for k in STATE_PARAM_KEYS)
    reps = max(10, 200 // n)
    times: dict[str, list[float]] = {c: [] for c in COMPILERS}
    for _ in range(rounds):
        for compiler, entry in entries.items():
            update, state = entry
            start = time.perf_counter()
            for i in range(reps):
                state, _ = update(state, batch, beta, noise, i % 2 == 1, act_obs)
            times[compiler].append((time.perf_counter() - start) / reps * 1e3)
            entry[1] = state
    median = {c: sorted(t)[len(t) // 2] for c, t in times.items()}
    return (f"{name:32s} {median['torch.compile']:9.3f} {median['direct']:9.3f} "
            f"{median['torch.compile'] / median['direct']:7.3f}x  {'yes' if same else 'NO'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--precision", default="bf16", choices=("f32", "bf16"))
    parser.add_argument("--threads", type=int, default=None, help="default: all cores")
    parser.add_argument("--rounds", type=int, default=6)
    args = parser.parse_args()
    torch.set_num_threads(args.threads or torch.get_num_threads())
    torch.set_flush_denormal(True)
    print(f"update time (ms, median of {args.rounds} alternating rounds), precision "
          f"{args.precision}, {torch.get_num_threads()} thread(s), torch {torch.__version__}")
    print(f"{'case':32s} {'t.compile':>9s} {'direct':>9s} {'speedup':>8s}  bit-identical")
    for case in CASES:
        print(compare(case, args.precision, args.rounds), flush=True)


if __name__ == "__main__":
    main()
