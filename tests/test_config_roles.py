"""Each config field declares its role once; stacks, resumes and sweeps derive from it."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import pytest

from ctoprl import config as cfg
from ctoprl.cli import main
from ctoprl.config import TrainConfig
from ctoprl.runs.packing import make_jobs
from ctoprl.training.builder import no_updates_warning

BASE = TrainConfig(algo="ctop", env="Hopper-v5").resolved()
TRACKING = ("wandb", "wandb_project", "wandb_group", "wandb_tags")


def other_value(name: str):
    """A valid value of field ``name`` other than BASE's."""
    value = getattr(BASE, name)
    special = {"env": "Walker2d-v5", "env_kwargs": '{"ctrl_cost_weight": 0.05}',
               "actor_hidden": "64,64", "critic_hidden": "64,64",
               "precision": "bf16", "device": "auto", "beta_init": "0.5",
               "bandit_arms": "-1,0,0.5", "algo": "top-td3", "wandb": True,
               "variant": "gamma",
               "wandb_project": "p", "wandb_group": "g", "wandb_tags": "a,b",
               "spsa_schedule": "spall", "spsa_perturbation": "bernoulli"}
    if name in special:
        return special[name]
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value / 2
    if value is None:
        return 0.5
    raise AssertionError(f"no other value for {name}")


# The fields an other value needs changed with it: spall leaves spsa_decay unset, and
# bernoulli is spall's.
COMPANIONS = {"spsa_schedule": {"spsa_decay": None},
              "spsa_perturbation": {"spsa_schedule": "spall", "spsa_decay": None}}


def test_every_field_has_a_known_role() -> None:
    roles = {f.name: f.metadata.get("role") for f in fields(TrainConfig)}
    assert {n: r for n, r in roles.items() if r not in cfg.ROLES} == {}


def test_derived_sets() -> None:
    assert cfg.RESUME_MUTABLE == ("total_steps", *TRACKING, "threads", "allow_slow_bf16")
    assert set(cfg.field_names(cfg.EXECUTION)) == {"compile", "device", "checkpoint_every"}
    assert cfg.field_names(cfg.PROCESS) == ("threads", "allow_slow_bf16")
    assert "seed" in cfg.IDENTITY_FIELDS and "bandit_decay" in cfg.IDENTITY_FIELDS
    assert not set(cfg.IDENTITY_FIELDS) & {"total_steps", "threads", "compile", "device",
                                           "allow_slow_bf16", *TRACKING}


def test_the_bf16_override_may_change_on_a_resume():
    """--allow-slow-bf16 is about the machine that trains, not what the run computes."""
    allowed = replace(BASE, precision="bf16", allow_slow_bf16=True)
    refused = replace(allowed, allow_slow_bf16=False)
    cfg.check_resume_config(allowed.to_dict(), refused, "run")  # no error
    cfg.check_resume_config(refused.to_dict(), allowed, "run")
    assert cfg.differences(allowed.to_dict(), refused, cfg.IDENTITY_FIELDS) == []


@pytest.mark.parametrize("name", cfg.field_names(*cfg.STACK_ROLES))
def test_configs_differing_in_a_shared_field_never_share_a_stack(name: str) -> None:
    other = replace(BASE, seed=1, **{name: other_value(name)}).resolved()
    assert cfg.stack_key(BASE) != cfg.stack_key(other)
    jobs = make_jobs([BASE, other], [Path("a"), Path("b")], processes=1)
    assert [len(j.configs) for j in jobs] == [1, 1]


@pytest.mark.parametrize("name", cfg.field_names(cfg.AGENT, cfg.CONTROLLER, cfg.PROCESS))
def test_per_agent_fields_do_not_split_a_stack(name: str) -> None:
    if name == "algo":  # cTOP and TOP-TD3 share a stack; TD3 does not
        other = replace(BASE, algo="top-td3").resolved()
    else:
        other = replace(BASE, **{name: other_value(name)}, **COMPANIONS.get(name, {})
                        ).resolved()
    assert cfg.stack_key(BASE) == cfg.stack_key(other)
    jobs = make_jobs([BASE, other], [Path("a"), Path("b")], processes=1)
    assert [len(j.configs) for j in jobs] == [2]


def test_td3_and_top_never_share_a_stack() -> None:
    td3 = replace(BASE, algo="td3", actor_hidden="256,256,256", critic_hidden="256,256,256",
                  random_steps=BASE.random_steps, learning_starts=BASE.learning_starts)
    assert cfg.stack_key(BASE) != cfg.stack_key(td3.resolved())


def test_differences_names_each_changed_identity_field() -> None:
    saved = BASE.to_dict()
    changed = replace(BASE, gamma=0.9, total_steps=5, threads=3)
    assert cfg.differences(saved, changed, cfg.IDENTITY_FIELDS) == [
        "--gamma (0.99 in the run, 0.9 now)"]
    # a saved config from before bandit_decay: the decay that run used, 1 - lr
    old = {k: v for k, v in saved.items() if k != "bandit_decay"}
    old["bandit_lr"] = 0.2
    now = replace(BASE, bandit_lr=0.2, bandit_decay=0.8)
    assert cfg.differences(old, now, cfg.IDENTITY_FIELDS) == []


@pytest.mark.parametrize("name", cfg.field_names(cfg.HOOKS))
def test_hook_fields_are_per_agent_identity_kept_by_a_resume(name: str) -> None:
    """--save-best and --stop-at-return: agents with other values share a stack; they are
    part of what a run is (a sweep compares them) and a resume may not change them."""
    other = replace(BASE, **{name: other_value(name)}).resolved()
    assert cfg.stack_key(BASE) == cfg.stack_key(other)
    jobs = make_jobs([BASE, other], [Path("a"), Path("b")], processes=1)
    assert [len(j.configs) for j in jobs] == [2]
    assert name in cfg.IDENTITY_FIELDS and name not in cfg.RESUME_MUTABLE
    with pytest.raises(cfg.ConfigError, match=f"--{cfg.kebab(name)}"):
        cfg.check_resume_config(BASE.to_dict(), other, "run")


def test_hook_fields() -> None:
    assert cfg.field_names(cfg.HOOKS) == ("save_best", "stop_at_return")


def test_tracking_fields() -> None:
    assert cfg.field_names(cfg.TRACKING) == TRACKING


@pytest.mark.parametrize("name", TRACKING)
def test_tracking_fields_are_per_agent_outside_identity_and_resume_mutable(name: str) -> None:
    """--wandb and its options: where a copy of the logs goes. Agents with other values share
    a stack, a sweep does not see another run in them, and a resume may change them (start
    tracking, stop it with --no-wandb, another project)."""
    other = replace(BASE, **{name: other_value(name)}).resolved()
    assert cfg.stack_key(BASE) == cfg.stack_key(other)
    jobs = make_jobs([BASE, other], [Path("a"), Path("b")], processes=1)
    assert [len(j.configs) for j in jobs] == [2]
    assert name not in cfg.IDENTITY_FIELDS and name in cfg.RESUME_MUTABLE
    assert cfg.differences(BASE.to_dict(), other, cfg.IDENTITY_FIELDS) == []
    cfg.check_resume_config(BASE.to_dict(), other, "run")  # no error
    cfg.check_resume_config(other.to_dict(), BASE, "run")


def test_a_run_too_short_to_learn_warns_once_in_one_line(tmp_path, capsys):
    """A learner's default learning_starts (TD3's 25,000; the SAC family's 10,000) past
    a short run's last step: one warning line for the stack, and the run still trains
    (random steps only); a run whose updates begin before its end gets none."""
    short = ["train", "--env", "Pendulum-v1", "--algo", "td3", "--seeds", "0,1",
             "--total-steps", "60", "--batch-size", "8", "--actor-hidden", "8",
             "--critic-hidden", "8", "--eval-every", "60", "--eval-episodes", "1",
             "--no-compile", "--threads", "1", "--processes", "1", "--no-progress"]
    assert main([*short, "--out", str(tmp_path / "short")]) == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warned == ["ctoprl: warning: --learning-starts 25000 is not below --total-steps "
                      "60: td3 will make no update (set --learning-starts lower for a short "
                      "run)"]
    sac = TrainConfig(algo="sac", env="Pendulum-v1", total_steps=5000).resolved()
    assert "--learning-starts 10000 is not below --total-steps 5000: sac" in \
        no_updates_warning(sac)
    assert no_updates_warning(replace(sac, learning_starts=1000)) is None
