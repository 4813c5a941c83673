"""Evaluation hooks: the best model, a stop at a target return, callbacks, and a stack in
which one agent stops while the others go on exactly as without it.

Runs are tiny (InvertedPendulum-v5, 600 env steps, 16-unit networks, eager updates, one
thread, an evaluation every 100 steps). cTOP seed 0 scores 5.5, 8.0, 10.5, 48.5, 8.0, 3.5
at env steps 100..600: its best evaluation is at step 400, and a target of 10 is first
reached at step 300.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from ctoprl import TrainConfig, Trainer
from ctoprl.algo.learner import actor_params
from ctoprl.cli import main
from ctoprl.runs.api import train, train_group
from ctoprl.runs.resume import classify_run
from ctoprl.storage.checkpoints import checkpoint_path, read_checkpoint
from ctoprl.storage.runfolder import read_status
from ctoprl.trained.saved import load_model
from tests.helpers import without_wall

TINY = dict(env="InvertedPendulum-v5", total_steps=600, random_steps=200, learning_starts=100,
            batch_size=32, actor_hidden="16,16", critic_hidden="16,16", n_quantiles=5,
            compile=False, eval_every=100, eval_episodes=2, checkpoint_every=200, threads=1)
QUIET = dict(progress=False, tensorboard=False, write_plots=False)
SCORES = [5.5, 8.0, 10.5, 48.5, 8.0, 3.5]  # cTOP seed 0, env steps 100..600


def config(**changes) -> TrainConfig:
    return TrainConfig(**{"algo": "ctop", "seed": 0, **TINY, **changes})


def evals(run_dir: Path) -> list[tuple[int, float]]:
    with open(run_dir / "evals.csv", newline="") as f:
        return [(int(r["env_step"]), float(r["return_mean"])) for r in csv.DictReader(f)]


def actor_of(path: Path) -> list[torch.Tensor]:
    saved = load_model(path)
    return saved.spec.actor_layout.unflatten(saved.stacks["actor"])


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """A 600-step run with --save-best, whose callback records the actor at every
    evaluation (taken from the trainer's stack as the evaluation saw it)."""
    out = tmp_path_factory.mktemp("hooks") / "ref"
    actors: dict[int, list[torch.Tensor]] = {}
    events = []

    def record(event):
        events.append(event)
        actors[event.env_step] = [p.detach().clone() for p in
                                  actor_params(trainer.spec, trainer.stack.state)]

    trainer = Trainer.fresh([config(save_best=True)], [out], callbacks=[record], **QUIET)
    result = trainer.run()[0]
    return {"out": out, "actors": actors, "events": events, "result": result}


def test_callbacks_see_every_evaluation(reference):
    events = reference["events"]
    assert [(e.index, e.env_step, round(e.mean, 1)) for e in events] == \
        [(0, 100 * (k + 1), s) for k, s in enumerate(SCORES)]
    assert [round(e.best, 1) for e in events] == [5.5, 8.0, 10.5, 48.5, 48.5, 48.5]
    first = events[0]
    assert first.run_dir == reference["out"] and first.config.seed == 0
    assert len(first.returns) == 2 and first.mean == pytest.approx(sum(first.returns) / 2)
    assert [(s, round(m, 1)) for s, m in evals(reference["out"])] == \
        [(e.env_step, round(e.mean, 1)) for e in events]
    assert reference["result"]["state"] == "finished"


def test_best_model_is_the_actor_of_the_best_evaluation(reference):
    out, actors = reference["out"], reference["actors"]
    assert max(evals(out), key=lambda r: r[1])[0] == 400
    best = actor_of(out / "best_model.pt")
    assert same(best, [p.cpu() for p in actors[400]])
    assert not same(best, [p.cpu() for p in actors[600]])  # the final one is another
    assert same(actor_of(out / "final_model.pt"), [p.cpu() for p in actors[600]])
    saved = read_checkpoint(checkpoint_path(out, 600))["agent"]
    assert saved["best_eval"] == max(m for _, m in evals(out))


def test_resumed_run_keeps_the_better_best(reference, tmp_path):
    """Stopped at 400 (its best), extended to 600: the worse scores of steps 500 and 600
    must not replace the best model, since the checkpoint holds the best so far."""
    out = tmp_path / "run"
    train(config(save_best=True, total_steps=400), out, **QUIET)
    assert same(actor_of(out / "best_model.pt"), actor_of(out / "final_model.pt"))
    train(config(save_best=True), out, resume=True, **QUIET)
    assert evals(out) == evals(reference["out"])
    assert same(actor_of(out / "best_model.pt"), actor_of(reference["out"] / "best_model.pt"))
    with pytest.raises(Exception, match="--save-best"):  # a resume keeps the hooks
        train(config(save_best=False, total_steps=700), out, resume=True, **QUIET)


def test_stop_at_return_cli_status_and_resume(reference, tmp_path, capsys):
    out = tmp_path / "stop"
    args = ["train", "--out", str(out), "--no-progress", "--algo", "ctop", "--seed", "0"]
    args += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items() if k != "compile"]
    code = main(args + ["--no-compile", "--save-best", "--stop-at-return", "10"])
    printed = capsys.readouterr().out
    assert code == 0
    why = "reached return 10.5 >= target 10 at env step 300"
    assert f"stopped: ctop seed 0 on InvertedPendulum-v5: final evaluation 10.5 ({why})" \
        in printed
    status = read_status(out)
    assert (status["state"], status["env_step"], status["message"]) == ("stopped", 300, why)
    assert evals(out) == evals(reference["out"])[:3]
    ref_episodes = list(csv.DictReader(open(reference["out"] / "episodes.csv")))
    assert list(csv.DictReader(open(out / "episodes.csv"))) == \
        [r for r in ref_episodes if int(r["env_step"]) <= 300]
    at_300 = [p.cpu() for p in reference["actors"][300]]
    assert same(actor_of(out / "final_model.pt"), at_300)
    assert same(actor_of(out / "best_model.pt"), at_300)

    assert main(["status", str(out)]) == 0
    assert "stopped  300/600" in capsys.readouterr().out
    before = (out / "evals.csv").read_bytes()
    assert main(["train", "--resume", str(out), "--total-steps", "900", "--no-progress"]) == 0
    assert f"stopped: ctop seed 0 on InvertedPendulum-v5: final evaluation 10.5 ({why})" \
        in capsys.readouterr().out
    assert (out / "evals.csv").read_bytes() == before
    assert read_status(out)["state"] == "stopped"
    decision = classify_run(
        config(save_best=True, stop_at_return=10.0, total_steps=900).resolved(), out)
    assert (decision.disposition, decision.step) == ("skip", 300)


def test_one_agent_stopping_leaves_the_others_unchanged(tmp_path):
    """A stack of three, 400 env steps, once without hooks and once with agent 0 stopping
    at a target at step 300 (agent 2's target is never reached): agents 1 and 2 write the
    same bytes, through the evaluation after the stop."""
    plain = [config(total_steps=400), config(seed=1, total_steps=400),
             config(algo="top-td3", seed=2, total_steps=400)]
    hooked = [replace(plain[0], stop_at_return=10.0), plain[1],
              replace(plain[2], stop_at_return=1e6)]
    ref_dirs = [tmp_path / "ref" / str(i) for i in range(3)]
    dirs = [tmp_path / "hooked" / str(i) for i in range(3)]
    train_group(plain, ref_dirs, **QUIET)
    seen = []
    results = train_group(hooked, dirs, callbacks=[lambda e: seen.append(e.index)], **QUIET)
    assert [r["state"] for r in results] == ["stopped", "finished", "finished"]
    assert seen == [0, 1, 2] * 3 + [1, 2]  # a stopped agent is evaluated no more
    for ref, other in zip(ref_dirs[1:], dirs[1:]):
        assert (other / "episodes.csv").read_bytes() == (ref / "episodes.csv").read_bytes()
        assert without_wall(other / "evals.csv") == without_wall(ref / "evals.csv")
    assert read_status(dirs[0])["env_step"] == 300
    assert without_wall(dirs[0] / "evals.csv") == without_wall(ref_dirs[0] / "evals.csv")[:4]
    saved = read_checkpoint(checkpoint_path(dirs[0], 400))["agent"]
    assert (saved["active"], saved["outcome"], saved["env_step"]) == (False, "stopped", 300)


def test_a_callback_stops_its_agent_with_its_reason(tmp_path):
    out = tmp_path / "cb"
    result = train(config(total_steps=400), out, callbacks=[
        lambda e: e.env_step == 200 and f"enough at {e.env_step}"], **QUIET)
    assert (result["state"], result["message"]) == ("stopped", "enough at 200")
    assert read_status(out)["env_step"] == 200
    with pytest.raises(TypeError, match="callable"):
        train(config(), tmp_path / "bad", callbacks=[42], **QUIET)


def recipe() -> str:
    """The Optuna recipe's code, as the README shows it."""
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    block = readme.split("<!-- optuna-recipe", 1)[1].split("```python\n", 1)[1]
    return block.split("```", 1)[0]


def test_readme_optuna_recipe_prunes_a_trial(tmp_path, monkeypatch):
    """The README's study, for two tiny Pendulum-v1 trials: the first completes with its
    final evaluation, the second is pruned at its first evaluation that falls below the
    first trial's (MedianPruner after one trial), and its run is left stopped there."""
    optuna = __import__("optuna")  # in the dev extra (pyproject.toml, constraints.txt)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    code = recipe()
    tiny = {**TINY, "env": "Pendulum-v1", "total_steps": 400, "checkpoint_every": 400}
    for line in ("BASE = ", "OUT = "):
        assert line in code
    code = code.replace("n_trials=20", "n_trials=2").replace("print(study.best_params)", "")
    lines = [ln for ln in code.splitlines() if not ln.startswith(("BASE = ", "OUT = "))]
    monkeypatch.chdir(tmp_path)
    space = {"BASE": TrainConfig(algo="ctop", **tiny), "OUT": tmp_path / "optuna"}
    exec(compile("\n".join(lines), "README.md (optuna recipe)", "exec"), space)
    first, second = space["study"].trials
    assert first.state == optuna.trial.TrialState.COMPLETE
    assert first.value == evals(tmp_path / "optuna" / "trial_0")[-1][1]
    assert first.intermediate_values == dict(evals(tmp_path / "optuna" / "trial_0"))
    assert second.state == optuna.trial.TrialState.PRUNED
    run = tmp_path / "optuna" / "trial_1"
    status = read_status(run)
    reported = evals(run)
    assert second.intermediate_values == dict(reported)
    assert status["state"] == "stopped" and status["env_step"] == reported[-1][0] < 400
    assert reported[-1][1] < first.intermediate_values[reported[-1][0]]
    assert status["message"] == f"stopped by callback prune at env step {reported[-1][0]}"
