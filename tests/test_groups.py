"""Many agents in one process: a stacked agent is the same agent as when trained alone."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from ctoprl import TrainConfig
from ctoprl.algo.learner import init_agent_state, make_update_fn
from ctoprl.config import stack_key as group_key
from ctoprl.hardware import bf16_native, cpu_info
from ctoprl.runs.api import train, train_group
from ctoprl.runs.packing import StackJob as Job
from ctoprl.runs.packing import make_jobs, parse_seeds
from ctoprl.trained.saved import load_model
from ctoprl.training.builder import learner_spec

TINY = dict(env="Hopper-v5", total_steps=500, random_steps=200, learning_starts=100,
            batch_size=32, actor_hidden="32,32", critic_hidden="32,32", compile=False,
            eval_every=250, eval_episodes=1, threads=1)


def rows(path: Path, drop: tuple[str, ...] = ()) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def test_agent_in_group_equals_agent_alone(tmp_path):
    """Same seed, f32, eager: same env interaction and the same parameters after ~400 updates.

    Each agent draws replay indices and noise from its own generators and the stacked matmul
    computes every agent's slice with the same kernel, so on a CPU the results agree bit for
    bit here; the tolerance (1e-6 relative) only allows for a BLAS that blocks a batched
    product differently from a single one.
    """
    solo = TrainConfig(algo="ctop", seed=0, **TINY)
    train(solo, tmp_path / "solo", progress=False, tensorboard=False, write_plots=False)
    partner = TrainConfig(algo="top-td3", seed=1, **TINY)
    train_group([solo, partner], [tmp_path / "g0", tmp_path / "g1"], progress=False,
                tensorboard=False)
    assert rows(tmp_path / "solo" / "episodes.csv") == rows(tmp_path / "g0" / "episodes.csv")
    assert rows(tmp_path / "solo" / "evals.csv", ("wall_s",)) == \
        rows(tmp_path / "g0" / "evals.csv", ("wall_s",))
    alone = load_model(tmp_path / "solo" / "final_model.pt").stacks
    grouped = load_model(tmp_path / "g0" / "final_model.pt").stacks
    for key in ("actor", "critic", "actor_target", "critic_target"):
        torch.testing.assert_close(alone[key], grouped[key], rtol=1e-6, atol=1e-7)
    # The partner really is another agent: other seed, other trajectory.
    assert rows(tmp_path / "g1" / "episodes.csv") != rows(tmp_path / "g0" / "episodes.csv")


def test_ctop_and_top_td3_share_a_group_td3_does_not():
    configs = [TrainConfig(algo=a, seed=s, **TINY).resolved()
               for a in ("ctop", "top-td3", "td3") for s in (0, 1)]
    keys = [group_key(c) for c in configs]
    assert keys[0] == keys[1] == keys[2] == keys[3]
    assert keys[4] == keys[5] != keys[0]
    jobs = make_jobs(configs, [Path(f"/x/{i}") for i in range(6)], processes=1)
    assert sorted(len(j.configs) for j in jobs) == [2, 4]
    assert all(isinstance(j, Job) for j in jobs)
    split = make_jobs(configs, [Path(f"/x/{i}") for i in range(6)], processes=2)
    assert sorted(len(j.configs) for j in split) == [1, 1, 2, 2]


def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,3,7") == [0, 3, 7]
    assert parse_seeds("0-2,9") == [0, 1, 2, 9]


@pytest.mark.skipif(not bf16_native("cpu"), reason="bf16 matmuls are emulated on this CPU "
                    f"({cpu_info().lacks()}): 200 bf16 updates took ~90 s on an AVX2 EPYC")
@pytest.mark.parametrize("algo", ["ctop", "td3"])
def test_bf16_updates_stay_close_to_f32(algo):
    """bf16 hidden matmuls with f32 masters: Q-values after 200 identical updates.

    Both runs see the same batches and noise; the relative difference of the critics'
    outputs on a fixed probe batch is the figure the README reports (about 1e-2 or less).
    """
    torch.manual_seed(0)
    obs_dim, act_dim, n, batch_size = 11, 3, 1, 64
    data = {"obs": torch.randn(200, n, batch_size, obs_dim),
            "action": torch.rand(200, n, batch_size, act_dim) * 2 - 1,
            "reward": torch.randn(200, n, batch_size),
            "next_obs": torch.randn(200, n, batch_size, obs_dim),
            "terminated": (torch.rand(200, n, batch_size) < 0.05).float()}
    noise = torch.randn(200, n, batch_size, act_dim)
    q = {}
    for precision in ("f32", "bf16"):
        config = replace(TrainConfig(algo=algo, **TINY), actor_hidden="64,64",
                         critic_hidden="64,64", precision=precision).resolved()
        spec = learner_spec(config, obs_dim, act_dim)
        state = init_agent_state(spec, [torch.Generator().manual_seed(0)])
        update = make_update_fn(spec, compile=False)
        for i in range(200):
            batch = {k: v[i] for k, v in data.items()}
            state, _ = update(state, batch, torch.tensor([-0.5]), noise[i], i % 2 == 1)
        from ctoprl.algo.learner import critic_forward, critic_params

        q1, q2 = critic_forward(spec, critic_params(spec, state), data["obs"][0],
                                data["action"][0])
        q[precision] = torch.cat([q1, q2]).float()
    rel = ((q["bf16"] - q["f32"]).norm() / q["f32"].norm()).item()
    print(f"{algo}: relative Q difference bf16 vs f32 after 200 updates: {rel:.4%}")
    assert rel < 0.05, rel
    assert rel > 0.0  # bf16 really ran in lower precision


def test_plan_refuses_replay_larger_than_free_memory(tmp_path, monkeypatch, capsys):
    from ctoprl import cli
    from ctoprl.runs import packing

    monkeypatch.setattr(packing, "available_memory", lambda: 2**20)  # 1 MiB free
    out = tmp_path / "run"
    code = cli.main(["train", "--algo", "ctop,top-td3", "--seeds", "0-2", "--env", "Hopper-v5",
                     "--buffer-size", "1000000", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("ctoprl: error: the replay buffers need")
    assert not out.exists()
