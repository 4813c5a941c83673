"""The eager update with torch.autograd.grad (what ctoprl runs eager) against the same
update with torch.func.grad (what it traces for the compiled update), side by side.

Both are built in this one process from the same spec and timed in alternating rounds
(median of the rounds); their states after the same updates are compared bit for bit:

    python bench/autodiff_ab.py                 # the tests' 8-unit networks, one thread
    python bench/autodiff_ab.py --hidden 256,256
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import ctoprl.algo.learner as learner  # noqa: E402
from ctoprl.hardware import describe  # noqa: E402


def functorch_grad(objective, traced):
    return torch.func.grad(objective, has_aux=True)


def make(spec, functorch: bool):
    """The eager update; ``functorch``: with learner's gradient swapped for func.grad while
    it runs (the module global is looked up at each call)."""
    inner = learner.make_update_fn(spec, compile=False)
    if not functorch:
        return inner

    def update(*args):
        kept, learner.grad_with_aux = learner.grad_with_aux, functorch_grad
        try:
            return inner(*args)
        finally:
            learner.grad_with_aux = kept

    return update


def inputs(spec, n: int, batch: int):
    g = torch.Generator().manual_seed(0)
    b = {"obs": torch.randn(n, batch, spec.obs_dim, generator=g),
         "action": torch.rand(n, batch, spec.act_dim, generator=g) * 2 - 1,
         "reward": torch.randn(n, batch, generator=g),
         "next_obs": torch.randn(n, batch, spec.obs_dim, generator=g),
         "terminated": torch.zeros(n, batch)}
    return b, torch.randn(n, batch, spec.act_dim, generator=g), torch.zeros(n)


def run(update, state, batch, noise, beta, steps: int):
    for i in range(steps):
        state, _ = update(state, batch, beta, noise, i % 2 == 1)
    return state


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hidden", default="8", help="hidden sizes, e.g. 256,256")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--agents", type=int, default=1)
    p.add_argument("--updates", type=int, default=200, help="per round")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    hidden = tuple(int(h) for h in a.hidden.split(","))
    print(f"eager update, autograd.grad vs func.grad; {describe('cpu')}, torch "
          f"{torch.__version__}, {a.threads} thread(s), hidden {hidden}, batch {a.batch}")
    for kind in ("td3", "top"):
        spec = learner.LearnerSpec(
            kind=kind, obs_dim=11, act_dim=3, actor_hidden=hidden, critic_hidden=hidden,
            n_quantiles=3 if kind == "top" else 1, gamma=0.99, tau=0.005, actor_lr=3e-4,
            critic_lr=3e-4, target_noise=0.2, target_noise_clip=0.5, kappa=1.0,
            sigma_eps=1e-4)
        state = learner.init_agent_state(
            spec, [torch.Generator().manual_seed(i) for i in range(a.agents)])
        batch, noise, beta = inputs(spec, a.agents, a.batch)
        updates = {"autograd": make(spec, False), "functorch": make(spec, True)}
        ends = {k: run(u, state, batch, noise, beta, 10) for k, u in updates.items()}
        same = all(torch.equal(ends["autograd"][k], ends["functorch"][k]) for k in state)
        times = {k: [] for k in updates}
        for _ in range(a.rounds):
            for k, u in updates.items():
                t = time.perf_counter()
                run(u, state, batch, noise, beta, a.updates)
                times[k].append((time.perf_counter() - t) / a.updates * 1e3)
        med = {k: statistics.median(v) for k, v in times.items()}
        print(f"{kind:4s} autograd {med['autograd']:.2f} ms/update, functorch "
              f"{med['functorch']:.2f} ms/update: {med['functorch'] / med['autograd']:.2f}x; "
              f"states after 10 updates bit-identical: {same}")


if __name__ == "__main__":
    main()
