"""The stacked replay buffer (ctoprl.training.replay): adds, the ring's wrap-around, and
sampling from each agent's own seeded generator."""

from __future__ import annotations

import numpy as np
import torch

from ctoprl.training.replay import StackedReplay

N, CAPACITY, OBS, ACT = 2, 4, 3, 1


def transition(t: int) -> tuple[np.ndarray, ...]:
    """The t-th transition of both agents: agent k's values are t + 100 k (obs), ..."""
    base = np.array([t, t + 100], dtype=np.float64)
    return (np.repeat(base[:, None], OBS, 1), -base[:, None], base / 10,
            np.repeat(base[:, None] + 0.5, OBS, 1), (base % 2 == 1).astype(np.float64))


def filled(steps: int) -> StackedReplay:
    replay = StackedReplay(N, CAPACITY, OBS, ACT)
    for t in range(steps):
        replay.add(*transition(t))
    return replay


def test_add_fills_slots_in_order_for_every_agent():
    replay = filled(3)
    assert (replay.ptr, replay.size) == (3, 3)
    assert replay.data["obs"][:, :3, 0].tolist() == [[0, 1, 2], [100, 101, 102]]
    assert replay.data["obs"][:, 3].abs().sum() == 0  # not written yet
    assert replay.data["action"][1, :3, 0].tolist() == [-100, -101, -102]
    assert replay.data["reward"][0, :3].tolist() == torch.tensor([0, 0.1, 0.2]).tolist()
    assert replay.data["next_obs"][0, 2].tolist() == [2.5] * OBS
    assert replay.data["terminated"][:, :3].tolist() == [[0, 1, 0], [0, 1, 0]]
    assert all(v.dtype == torch.float32 for v in replay.data.values())
    assert StackedReplay.bytes_needed(N, CAPACITY, OBS, ACT) == sum(
        v.numel() * v.element_size() for v in replay.data.values()) == 288


def test_the_ring_wraps_over_the_oldest_transitions():
    replay = filled(CAPACITY + 2)  # transitions 0..5 into 4 slots: t lives in slot t % 4
    assert (replay.ptr, replay.size) == (2, CAPACITY)
    assert replay.data["obs"][:, :, 0].tolist() == [[4, 5, 2, 3], [104, 105, 102, 103]]
    assert replay.data["reward"][1].tolist() == torch.tensor([10.4, 10.5, 10.2, 10.3]).tolist()
    replay = filled(3 * CAPACITY + 1)  # many times round
    assert (replay.ptr, replay.size) == (1, CAPACITY)
    assert replay.data["obs"][0, :, 0].tolist() == [12, 9, 10, 11]


def test_sampling_draws_each_agents_rows_from_its_own_generator():
    replay = filled(CAPACITY + 2)
    gens = [torch.Generator().manual_seed(7), torch.Generator().manual_seed(8)]
    idx = replay.sample_indices(6, gens)
    assert idx.shape == (N, 6) and idx.dtype == torch.int64
    for k, seed in enumerate((7, 8)):  # the same draws as the agent's generator alone
        g = torch.Generator().manual_seed(seed)
        assert idx[k].tolist() == torch.randint(CAPACITY, (6,), generator=g).tolist()
    # an agent samples the same indices alone as in a stack: agent 1 in a stack of one
    alone = StackedReplay(1, CAPACITY, OBS, ACT)
    for t in range(CAPACITY + 2):
        alone.add(*(v[1:] for v in transition(t)))
    assert alone.sample_indices(6, [torch.Generator().manual_seed(8)])[0].tolist() == (
        idx[1].tolist())
    # the rows gathered are agent k's own transitions of those slots
    batch = replay.gather(idx)
    slot_to_t = {0: 4, 1: 5, 2: 2, 3: 3}
    for k in range(N):
        ts = [slot_to_t[i] + 100 * k for i in idx[k].tolist()]
        assert batch["obs"][k].tolist() == [[float(t)] * OBS for t in ts]
        assert batch["action"][k, :, 0].tolist() == [-float(t) for t in ts]
        assert batch["next_obs"][k, :, 0].tolist() == [t + 0.5 for t in ts]
        assert batch["terminated"][k].tolist() == [float(t % 2) for t in ts]
        for key in replay.data:  # as plain advanced indexing would give
            assert torch.equal(batch[key][k], replay.data[key][k, idx[k]])
    assert batch["reward"].shape == (N, 6) and batch["obs"].shape == (N, 6, OBS)


def test_sampling_never_reaches_an_unwritten_slot():
    replay = filled(3)
    idx = replay.sample_indices(2000, [torch.Generator().manual_seed(s) for s in (0, 1)])
    assert idx.min() == 0 and idx.max() == 2  # all of 0..2 drawn, never slot 3
