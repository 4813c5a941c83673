"""The learner registry: the built-in entries say what the package asked of each learner
by name before, and a learner registered from this file alone goes through every command.

``TOY`` is a learner of this file's own: TOP's quantile critics with a beta fixed at its
``--beta-init`` for the whole run. The ``toy`` fixture registers it (and removes it after);
a spawned worker process finds it here through ``ctoprl.learners.import_plugins``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ctoprl import learners
from ctoprl.algo.controllers import OptimismController
from ctoprl.cli import build_parser, main
from ctoprl.config import ConfigError, TrainConfig, stack_key
from ctoprl.learners import Learner, ReportStyle
from ctoprl.options import BetaInit, Part, QuantileOptions, Td3Options, flat
from ctoprl.training.builder import learner_spec, make_controller, options_of
from ctoprl.variants import inert_fields


class FixedBeta(OptimismController):
    """beta = the config's beta_init, every episode; nothing learned, nothing drawn."""

    name = "fixed"
    columns = ("beta",)

    def __init__(self, beta: float) -> None:
        super().__init__()
        self._beta = beta

    def _begin(self) -> float:
        return self._beta

    def _end(self, episode_return: float) -> dict[str, float]:
        return {"beta": self._beta}


@dataclass(frozen=True)
class ToyOptions(Part):
    """What the toy's controller reads, typed: its beta, read from ``--beta-init``."""

    beta: BetaInit = flat("beta_init", read=BetaInit.parse)


def toy_controller(run, rng) -> FixedBeta:
    return FixedBeta(run.controller.beta.low)


def toy_check(config) -> None:
    if BetaInit.parse(config.beta_init).drawn:
        raise ConfigError("toy-fixed needs a number for --beta-init")


TOY = Learner(
    name="toy-fixed", label="Toy-fixed", card="toy-fixed (a test's own): TOP-TD3 at a fixed beta",
    controller=toy_controller, critic="top", optimism="none", options=ToyOptions,
    critic_options=QuantileOptions,
    defaults=dict(random_steps=40, learning_starts=40, actor_hidden="8",
                  critic_hidden="8", beta_init="-0.5"),
    report=ReportStyle(), check=toy_check)

TINY = ["--env-kwargs", '{"max_episode_steps": 20}', "--total-steps", "80", "--batch-size", "8",
        "--n-quantiles", "3", "--eval-every", "80", "--eval-episodes", "1",
        "--checkpoint-every", "40", "--no-compile", "--threads", "1", "--no-progress"]


@pytest.fixture
def toy():
    learners.register(TOY)
    try:
        yield TOY
    finally:
        learners.unregister(TOY.name)


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_builtin_entries_say_what_was_asked_by_name() -> None:
    assert learners.names()[:4] == ("td3", "top-td3", "ctop", "ctop-bias")
    assert {n: learners.learner(n).critic for n in learners.names()[:4]} == {
        "td3": "td3", "top-td3": "top", "ctop": "top", "ctop-bias": "top"}
    assert TrainConfig(algo="td3").resolved().learning_starts == 25_000
    assert TrainConfig(algo="ctop").resolved().learning_starts == 1_000
    bias = TrainConfig(algo="ctop-bias").resolved()
    assert (bias.beta_min, bias.beta_max, bias.beta_init) == (-2.0, 1.0, "0")
    assert stack_key(TrainConfig(algo="ctop").resolved()) == stack_key(
        TrainConfig(algo="top-td3").resolved())
    assert stack_key(TrainConfig(algo="ctop").resolved()) != stack_key(
        TrainConfig(algo="td3").resolved())
    # the SAC family (SPEC 9): stacks of its own, TOP-SAC beside cTOP-SAC
    key = {a: stack_key(TrainConfig(algo=a).resolved()) for a in learners.names()[:7]}
    assert key["top-sac"] == key["ctop-sac"] != key["top-td3"]
    assert key["sac"] not in (key["td3"], key["top-sac"])
    assert TrainConfig(algo="sac").resolved().learning_starts == 10_000
    with pytest.raises(ConfigError, match="unknown algorithm 'dqn'; choose one of td3, "
                                          "top-td3, ctop, ctop-bias, sac, top-sac, ctop-sac"):
        TrainConfig(algo="dqn").resolved()


def test_a_quantile_critic_without_its_part_is_refused_when_registered() -> None:
    with pytest.raises(ValueError, match="'toy-bare': a quantile critic reads its part: "
                                         "give critic_options"):
        Learner(name="toy-bare", label="Toy", card="-", controller=toy_controller,
                critic="top")


def test_a_registered_learner_is_a_config_a_spec_and_a_controller(toy) -> None:
    config = TrainConfig(algo="toy-fixed", batch_size=8).resolved()
    assert (config.random_steps, config.actor_hidden, config.beta_init) == (40, "8", "-0.5")
    spec = learner_spec(config, 3, 1)
    assert (spec.kind, spec.n_quantiles, spec.actor_hidden) == ("top", 50, (8,))
    ctl = make_controller(config, np.random.default_rng(0))
    assert isinstance(ctl, FixedBeta) and ctl.begin_episode() == -0.5
    # it reads its parts (the TD3 family's, TOP's critic's, its own beta_init); the
    # bandit's, SPSA's and the SAC family's are inert
    run = options_of(config)
    assert (type(run.family), type(run.critic), run.critic.n_quantiles) == (
        Td3Options, QuantileOptions, 50)
    inert = inert_fields(config)
    assert not {"n_quantiles", "beta_init", "policy_delay", "target_noise"} & inert
    assert {"alpha_lr", "soft_target"} <= inert
    assert {"bandit_lr", "spsa_lr", "bias_lr", "beta_min"} <= inert
    with pytest.raises(ConfigError, match="toy-fixed needs a number"):
        TrainConfig(algo="toy-fixed", batch_size=8, beta_init="uniform(-1,1)").resolved()
    help_text = _train_help()
    assert ("learner: td3, top-td3, ctop, ctop-bias, sac, top-sac, ctop-sac or toy-fixed"
            in help_text)
    assert "toy-fixed: 40" in help_text  # its warm-up beside the others'


def _train_help() -> str:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")  # noqa: SLF001
    return " ".join(sub.choices["train"].format_help().split())


def test_a_registered_learner_trains_sweeps_reports_evaluates_and_exports(
        toy, tmp_path: Path, capsys) -> None:
    solo = tmp_path / "solo"
    assert main(["train", "--algo", "toy-fixed", "--env", "Pendulum-v1", "--out", str(solo),
                 *TINY]) == 0
    saved = json.loads((solo / "config.json").read_text())["config"]
    assert saved["algo"] == "toy-fixed" and saved["beta_init"] == "-0.5"
    episodes = rows(solo / "episodes.csv")
    assert episodes and all(float(r["beta"]) == -0.5 for r in episodes)

    grid = tmp_path / "grid"  # two variants of the toy (it reads beta_init), td3 once
    assert main(["sweep", "--algos", "toy-fixed,td3", "--envs", "Pendulum-v1", "--seeds", "0",
                 "--grid", "beta_init=-0.5,0.5", "--out", str(grid), "--no-calibrate",
                 "--processes", "1", *TINY]) == 0  # each stack in a spawned worker
    variants = sorted(p.name for p in (grid / "Pendulum-v1").iterdir())
    assert variants == ["td3", "toy-fixed-beta_init=-0.5", "toy-fixed-beta_init=0.5"]
    betas = {float(r["beta"]) for r in rows(
        grid / "Pendulum-v1" / "toy-fixed-beta_init=0.5" / "seed_0" / "episodes.csv")}
    assert betas == {0.5}

    capsys.readouterr()
    assert main(["report", str(grid), "--no-plots", "--out", str(tmp_path / "rep")]) == 0
    table = (tmp_path / "rep" / "table.md").read_text()
    assert "Toy-fixed beta_init=-0.5" in table and "Toy-fixed beta_init=0.5" in table
    assert "TD3" in table

    assert main(["evaluate", str(solo), "--episodes", "1"]) == 0
    assert "return" in capsys.readouterr().out
    export = tmp_path / "export"
    assert main(["export", str(solo), "--out", str(export)]) == 0
    card = (export / "README.md").read_text()
    assert "toy-fixed (a test's own): TOP-TD3 at a fixed beta" in card
    assert json.loads((export / "config.json").read_text())["config"]["algo"] == "toy-fixed"


def test_each_stack_kind_has_its_own_words():
    """The sweep's calibration line names a stack by its kind: the SAC family's apart
    from the TD3 family's."""
    labels = {a: learners.learner(a).stack_label for a in
              ("td3", "top-td3", "ctop", "ctop-bias", "sac", "top-sac", "ctop-sac")}
    assert labels == {"td3": "td3", "top-td3": "top", "ctop": "top", "ctop-bias": "top",
                      "sac": "sac", "top-sac": "top-sac", "ctop-sac": "top-sac"}
