"""The update compiled with other inductor settings against the default, in one process.

Each variant is the same update (``make_update_fn``, the direct compile) with some
``torch._inductor.config`` settings added to the defaults; all are built in this one
process and timed in alternating rounds (median of the rounds), on random minibatches of
the shapes of a real run, and each one's state after the warm-up updates is compared bit
for bit with the default's. A variant that is not bit-identical changes the numerics:
it could only ever be an option, off by default.

    python bench/inductor_ab.py                          # TOP and TD3, f32, all cores
    python bench/inductor_ab.py --cases td3 --variants default,max-autotune --rounds 11
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctoprl.algo.learner import (  # noqa: E402
    CPU_COMPILE_OPTIONS,
    STATE_PARAM_KEYS,
    init_agent_state,
    make_update_fn,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))  # its sibling bench/compile_ab.py
from compile_ab import CASES as COMPILE_AB_CASES  # noqa: E402
from compile_ab import case_spec, make_inputs  # noqa: E402

# (name, kind, obs_dim, act_dim, hidden, agents): bench/compile_ab.py's cases.
CASES = dict(zip(("td3", "top", "top5"), COMPILE_AB_CASES))
# Inductor settings added to CPU_COMPILE_OPTIONS. "fp-contract-on" is the same code as the
# default with GCC (which treats -ffp-contract=on as off): it shows the noise of a run.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "min-chunk-4096": {"cpp.min_chunk_size": 4096},
    "inductor-1-thread": {"cpp.threads": 1},
    "fp-contract-on": {"cpp.enable_floating_point_contract_flag": "on"},
    "fp-contract-fast": {"cpp.enable_floating_point_contract_flag": "fast"},
    "unsafe-math": {"cpp.enable_unsafe_math_opt_flag": True},
    "max-autotune": {"max_autotune": True, "max_autotune_gemm_backends": "CPP,ATEN"},
    # Not an inductor setting: the update compiled and run with one torch thread
    # (torch.set_num_threads(1) around its compile and its rounds).
    "1-thread": {"threads": 1},
}


def compare(case: tuple, variants: list[str], precision: str, rounds: int) -> list[str]:
    name, kind, obs_dim, act_dim, hidden, n = case
    spec = case_spec(case, precision)
    batch, beta, noise, act_obs = make_inputs(obs_dim, act_dim, n)
    entries = {}
    threads = {v: VARIANTS[v].get("threads", torch.get_num_threads()) for v in variants}
    for variant in variants:
        torch.set_num_threads(threads[variant])
        options = {k: x for k, x in VARIANTS[variant].items() if k != "threads"}
        update = make_update_fn(spec, compile=True,
                                compile_options={**CPU_COMPILE_OPTIONS, **options})
        state = init_agent_state(spec, [torch.Generator().manual_seed(i) for i in range(n)])
        for i in range(4):  # compiles both graphs
            state, _ = update(state, batch, beta, noise, i % 2 == 1, act_obs)
        entries[variant] = [update, state]
    reference = entries[variants[0]][1]
    same = {v: all(torch.equal(entries[v][1][k], reference[k]) for k in STATE_PARAM_KEYS)
            for v in variants}
    reps = max(10, 100 // n)
    times: dict[str, list[float]] = {v: [] for v in variants}
    for _ in range(rounds):
        for variant, entry in entries.items():
            update, state = entry
            torch.set_num_threads(threads[variant])
            start = time.perf_counter()
            for i in range(reps):
                state, _ = update(state, batch, beta, noise, i % 2 == 1, act_obs)
            times[variant].append((time.perf_counter() - start) / reps * 1e3)
            entry[1] = state
    torch.set_num_threads(threads[variants[0]])
    median = {v: sorted(t)[len(t) // 2] for v, t in times.items()}
    base = median[variants[0]]
    return [f"{name:32s} {v:18s} {median[v]:8.3f} {base / median[v]:7.3f}x  "
            f"{'yes' if same[v] else 'NO'}" for v in variants]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--precision", default="f32", choices=("f32", "bf16"))
    parser.add_argument("--threads", type=int, default=None, help="default: all cores")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--cases", default="top,td3", help=f"of {','.join(CASES)}")
    parser.add_argument("--variants", default="default,min-chunk-4096,inductor-1-thread,"
                        "fp-contract-on,fp-contract-fast,unsafe-math",
                        help=f"of {','.join(VARIANTS)}; the first is the reference")
    args = parser.parse_args()
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(VARIANTS)}")
    torch.set_num_threads(args.threads or torch.get_num_threads())
    torch.set_flush_denormal(True)
    print(f"update time (ms, median of {args.rounds} alternating rounds), precision "
          f"{args.precision}, {torch.get_num_threads()} thread(s), torch {torch.__version__}, "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}")
    print(f"{'case':32s} {'variant':18s} {'ms':>8s} {'speedup':>8s}  bit-identical")
    for case in args.cases.split(","):
        for line in compare(CASES[case], variants, args.precision, args.rounds):
            print(line, flush=True)


if __name__ == "__main__":
    main()
