"""Files written before the versioned Snapshot and the one saved-network layout still work.

tests/data/v1_run is a run folder written by the code before them (see tests/data/README.md):
its final_model.pt and best_model.pt hold per-layer lists (ctoprl-model-1), its checkpoints
carry no version (snapshot version 1). Its models load with the networks and actions of
the checkpoints they were saved beside, its checkpoints read as version 1 and resume as
their rewrite in today's form does; and a run of today's code whose checkpoint is
rewritten in the old form (a dict as the old code wrote it) resumes bit for bit as the
uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import ctoprl
from ctoprl.config import TrainConfig
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.schema import SNAPSHOT_VERSION, Snapshot
from ctoprl.trained.saved import load_model
from ctoprl.training.models import save_model, spec_from_dict
from tests.helpers import assert_same_model, assert_same_run, copy_run, quiet_train

V1_RUN = Path(__file__).parent / "data" / "v1_run"
V1_STEP = 60  # the fixture's last checkpoint (its final model's networks)


def raw(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def observations(n: int = 16) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (n, 3)).astype(np.float32)


def assert_same_tree(a, b, where="") -> None:
    """Two on-disk forms equal: the same keys, equal tensors and values."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (where, a.keys(), b.keys())
        for key in a:
            assert_same_tree(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same_tree(x, y, f"{where}[{k}]")
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), (where, a, b)


# --------------------------------------------------------------------------- old models
def test_old_final_and_best_models_load_as_the_checkpoints_beside_them():
    final, best = V1_RUN / "final_model.pt", V1_RUN / "best_model.pt"
    assert raw(final)["format"] == raw(best)["format"] == "ctoprl-model-1"  # per-layer lists
    assert isinstance(raw(final)["actor"], list)
    model = load_model(final)
    # the run's newest checkpoint holds the same networks as its final model
    state = raw(ckpt.checkpoint_path(V1_RUN, V1_STEP))["state"]
    assert model.stacks.keys() == {"actor", "actor_target", "critic", "critic_target"}
    for key, stack in model.stacks.items():
        assert torch.equal(stack, state[key]), key
    assert (model.env_step, model.kind, model.config["algo"]) == (60, "final model", "top-td3")
    # the best evaluation (evals.csv: -1489.18 at 30, -1321.58 at 60) is the last one
    for key, stack in load_model(best).stacks.items():
        assert torch.equal(stack, state[key]), key
    # and the policy plays the checkpoint's actions, bit for bit
    obs = observations()
    from_model = ctoprl.load_policy(V1_RUN)
    from_checkpoint = ctoprl.load_policy(V1_RUN, step=V1_STEP)
    assert from_model.kind == "final model" and from_checkpoint.kind == "checkpoint"
    assert np.array_equal(from_model(obs), from_checkpoint(obs))
    assert not np.array_equal(from_model(obs), ctoprl.load_policy(V1_RUN, step=30)(obs))


def old_layout(path: Path, spec, stacks: dict, config: dict) -> None:
    """A model file as the code before the one layout wrote it: each network a list of
    per-layer tensors [W0, b0, ...], W [rows, in, out]."""
    data = {"format": "ctoprl-model-1", "spec": dataclasses.asdict(spec), "config": config}
    for key in ("actor", "critic", "actor_target", "critic_target"):
        layout = spec.actor_layout if key.startswith("actor") else spec.critic_layout
        data[key] = [p.clone() for p in layout.unflatten(stacks[key])]
    ckpt.write_model_file(path, data)


def test_a_model_in_the_old_layout_loads_as_todays_writer_saves_it(tmp_path):
    snapshot = Snapshot.from_dict(raw(ckpt.checkpoint_path(V1_RUN, V1_STEP)), "fixture")
    spec, config = spec_from_dict(snapshot.spec), TrainConfig.from_dict(snapshot.config)
    new, old = tmp_path / "new" / "final_model.pt", tmp_path / "old" / "final_model.pt"
    for path in (new, old):
        path.parent.mkdir()
        shutil.copy(V1_RUN / "config.json", path.parent)
    save_model(new, spec, snapshot.state, 0, config)
    assert raw(new)["format"] == ckpt.MODEL_FORMAT == "ctoprl-model-2"
    old_layout(old, spec, snapshot.state, config.to_dict())
    assert_same_model(new, old)
    obs = observations()
    assert np.array_equal(ctoprl.load_policy(new)(obs), ctoprl.load_policy(old)(obs))
    assert np.array_equal(ctoprl.load_policy(old)(obs[:1]), ctoprl.load_policy(new)(obs[:1]))


# --------------------------------------------------------------------------- old checkpoints
def test_an_unversioned_checkpoint_reads_as_version_1_and_round_trips():
    data = raw(ckpt.checkpoint_path(V1_RUN, V1_STEP))
    assert "version" not in data
    snapshot = Snapshot.from_dict(data, "fixture")
    assert snapshot.version == 1 and SNAPSHOT_VERSION == 2
    # an update after each env step once 30 transitions are stored: at 30, 31, ..., 60
    assert (snapshot.env_step, snapshot.loop.n_updates, snapshot.replay.chunks) == (
        60, 31, [(0, 30), (30, 60)])
    assert snapshot.agent.best_eval == pytest.approx(-1321.579051985516)
    # today's form is the old one plus the version, every value the same
    assert_same_tree(snapshot.to_dict(), {**data, "version": 2})
    again = Snapshot.from_dict(snapshot.to_dict(), "again")
    assert again.version == 2
    assert_same_tree(again.to_dict(), snapshot.to_dict())


def test_version_1_entries_that_older_files_lack_are_filled():
    data = raw(ckpt.checkpoint_path(V1_RUN, V1_STEP))
    for key in ("best_eval", "outcome"):  # before the evaluation hooks
        del data["agent"][key]
    del data["env"]["next_action"]  # before the update computed the next action
    snapshot = Snapshot.from_dict(data, "old")
    assert (snapshot.agent.best_eval, snapshot.agent.outcome) == (-np.inf, "")
    assert snapshot.env.next_action is None
    data["agent"]["active"] = False  # then an inactive agent was a failed one
    assert Snapshot.from_dict(data, "old").agent.outcome == "failed"
    # a version 2 file must hold them
    with pytest.raises(ckpt.CheckpointError, match=r"^v2 is no complete checkpoint \(KeyError"):
        Snapshot.from_dict({**data, "version": 2}, "v2")


def test_a_newer_snapshot_is_refused_naming_the_file():
    data = {**raw(ckpt.checkpoint_path(V1_RUN, V1_STEP)), "version": SNAPSHOT_VERSION + 1}
    with pytest.raises(ckpt.CheckpointError,
                       match="^checkpoint 'x' holds a snapshot of version 3, written by a "
                             r"newer ctoprl \(this one reads up to 2\)$"):
        Snapshot.from_dict(data, "checkpoint 'x'")


def fixture_config(**changes) -> TrainConfig:
    saved = json.loads((V1_RUN / "config.json").read_text())["config"]
    return dataclasses.replace(TrainConfig.from_dict(saved), **changes)


def test_the_old_run_resumes_as_its_checkpoints_rewritten_today_do(tmp_path):
    """The fixture extended from its version-1 checkpoint of step 60 to 120 steps, and
    the same with that checkpoint rewritten in today's form (version 2): the same run."""
    old, new = copy_run(V1_RUN, tmp_path / "old"), copy_run(V1_RUN, tmp_path / "new")
    for _, path in ckpt.list_checkpoints(new):
        snapshot = Snapshot.from_dict(raw(path), str(path))
        ckpt.write_checkpoint(path, snapshot.to_dict())
        assert raw(path)["version"] == 2 and "version" not in raw(old / path.relative_to(new))
    cfg = fixture_config(total_steps=120)
    for run in (old, new):
        quiet_train(cfg, run, resume=True)
    assert_same_run(old, new)
    assert len((old / "evals.csv").read_text().splitlines()) == 1 + 4  # 30, 60, 90, 120
    assert_same_model(old / "final_model.pt", new / "final_model.pt")
    assert raw(old / "final_model.pt")["format"] == "ctoprl-model-2"  # written again, today's
    step, path = ckpt.latest_checkpoint(old)
    assert step == 120 and raw(path)["version"] == 2


SHORT = dict(env="Pendulum-v1", algo="top-td3", env_kwargs='{"max_episode_steps": 25}',
             total_steps=150, random_steps=50, learning_starts=50, batch_size=8,
             actor_hidden="8", critic_hidden="8", n_quantiles=3, eval_every=50,
             eval_episodes=1, log_every=50, checkpoint_every=50, compile=False, threads=1)


OPAQUE = ("config", "spec", "controller", "reset")


def key_tree(value):
    """The nested keys of an on-disk form (and the type of each leaf); the config, the
    spec and the controller's state are the config's and the controllers' business, the
    env's reset a seed or an RNG state."""
    if isinstance(value, dict):
        return {k: ("dict" if k in OPAQUE else key_tree(v)) for k, v in value.items()}
    return type(value).__name__


def test_a_checkpoint_in_the_old_form_resumes_identically(tmp_path):
    """A run of today's code, its checkpoint of step 100 written as the old code wrote it
    (no version), its newest dropped as a kill would: resumed, the uninterrupted run."""
    cfg = TrainConfig(**SHORT)
    ref = tmp_path / "ref"
    quiet_train(cfg, ref)
    run = copy_run(ref, tmp_path / "run")
    ckpt.checkpoint_path(run, 150).unlink()
    (run / "status.json").write_text(json.dumps({"state": "interrupted"}))
    path = ckpt.checkpoint_path(run, 100)
    legacy = {k: v for k, v in raw(path).items() if k != "version"}
    # the old form: the entries the old code wrote, as the fixture's file holds them
    fixture = raw(ckpt.checkpoint_path(V1_RUN, V1_STEP))
    assert key_tree(legacy) == key_tree(fixture)
    ckpt.write_checkpoint(path, legacy)
    assert Snapshot.from_dict(raw(path), "legacy").version == 1
    quiet_train(cfg, run, resume=True)
    assert_same_run(ref, run)
    assert len((ref / "episodes.csv").read_text().splitlines()) == 1 + 6  # 25-step episodes
    assert_same_model(run / "final_model.pt", ref / "final_model.pt")
