"""What ctoprl reads back from a run folder (issue 9): models, checkpoints and replay
chunks load weights-only, so a planted pickle is refused (one line, exit 2) without its
code running; and a config saved before ``bandit_decay`` existed still resumes.

Everything starts from one tiny real run (TOP-TD3 on Pendulum, 60 env steps, a
checkpoint every 30), copied per test.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from ctoprl.cli import main
from ctoprl.config import IDENTITY_FIELDS, TrainConfig, differences
from ctoprl.runs.manifest import load_run_config
from ctoprl.storage import checkpoints as ckpt
from ctoprl.trained.saved import load_model
from ctoprl.training.trainer import Trainer
from tests.helpers import PENDULUM_TOP_TD3, one_error_line, snapshot


class RunsCode:
    """Unpickling this runs a shell command that creates ``marker``: a crafted file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny") / "run"
    assert main(["train", "--out", str(out), *PENDULUM_TOP_TD3]) == 0
    return out


@pytest.fixture
def run(tiny_run, tmp_path) -> Path:
    return Path(shutil.copytree(tiny_run, tmp_path / "run"))


def plant(path: Path, marker: Path) -> None:
    """Replace ``path`` with its own content plus a code-running object, saved as torch
    does; first show that a full (not weights-only) load really runs the code."""
    data = torch.load(path, weights_only=True)
    data["extra"] = [torch.zeros(2), RunsCode(marker)]
    torch.save(data, path)
    torch.load(path, weights_only=False)
    assert marker.exists(), "the planted file does not run code: the test proves nothing"
    marker.unlink()


# --------------------------------------------------------------------------- real files
def test_files_of_a_real_run_load_weights_only(tiny_run):
    files = [tiny_run / "final_model.pt", *sorted((tiny_run / "checkpoints").glob("*.pt"))]
    assert [p.name for p in files] == ["final_model.pt", "replay_0-30.pt", "replay_30-60.pt",
                                       "step_30.pt", "step_60.pt"]
    for path in files:
        torch.load(path, map_location="cpu", weights_only=True)  # plain torch, no ctoprl
    spec = load_model(tiny_run / "final_model.pt").spec
    assert spec.actor_hidden == (8,) and spec.critic_hidden == (8,) and spec.n_quantiles == 3
    data = torch.load(tiny_run / "final_model.pt", weights_only=True)
    assert data["format"] == "ctoprl-model-2"
    assert data["spec"]["actor_hidden"] == (8,)  # a tuple survives the weights-only load
    assert data["config"]["env"] == "Pendulum-v1" and data["config"]["bandit_decay"] == 0.8
    # the saved layout: flat stacks [rows, P], P = 3 * 8 + 8 + 8 * 1 + 1 for the actor,
    # (3 + 1) * 8 + 8 + 8 * 3 + 3 for a critic of 3 quantiles
    assert {k: tuple(v.shape) for k, v in data["networks"].items()} == {
        "actor": (1, 41), "actor_target": (1, 41), "critic": (2, 67), "critic_target": (2, 67)}


def test_what_a_weights_only_load_refuses_is_never_written(tmp_path):
    ckpt.check_loadable({"a": [torch.ones(1), (1, 2.5, "x", None, True)]}, "payload")
    for bad, where in ((np.float64(0.5), "payload['beta']"), (tmp_path, "payload['beta']"),
                       ([np.int64(3)], "payload['beta'][0]")):
        with pytest.raises(TypeError, match="^" + re.escape(where)):
            ckpt.check_loadable({"beta": bad}, "payload")
    path = tmp_path / "checkpoints" / "step_1.pt"
    with pytest.raises(TypeError, match="numpy"):
        ckpt.write_checkpoint(path, {"format": ckpt.CHECKPOINT_FORMAT, "x": np.float32(1)})
    assert not path.parent.exists()  # refused before anything, the folder too, is made


# --------------------------------------------------------------------------- planted files
def test_evaluate_refuses_a_planted_model_without_running_it(run, tmp_path, capsys):
    marker = tmp_path / "pwned"
    model = run / "final_model.pt"
    plant(model, marker)
    capsys.readouterr()
    code = main(["evaluate", str(run)])
    printed = capsys.readouterr()
    assert code == 2, printed.out + printed.err
    one_error_line(printed.err, f"model {str(model)!r}", "could run code", "refused")
    assert printed.out == ""
    assert not marker.exists()


@pytest.mark.parametrize("planted", ["step_60.pt", "replay_30-60.pt"])
def test_resume_refuses_a_planted_checkpoint_without_running_it(run, tmp_path, capsys,
                                                                planted):
    marker = tmp_path / "pwned"
    path = run / "checkpoints" / planted
    plant(path, marker)
    before = snapshot(run)
    capsys.readouterr()
    # the run is finished: a longer --total-steps makes the resume load its checkpoints
    assert main(["train", "--resume", str(run), "--total-steps", "90", "--no-progress"]) == 2
    err = capsys.readouterr().err
    what = "checkpoint" if planted.startswith("step") else "replay chunk"
    one_error_line(err, f"{what} {str(path)!r}", "could run code", "refused")
    assert not marker.exists()
    # refused, not passed over for the older step_30.pt; nothing in the folder changed
    assert snapshot(run) == before
    with pytest.raises(ckpt.UnsafeFileError):
        ckpt.latest_checkpoint(run)
    assert not marker.exists()


def test_sweep_refuses_a_planted_checkpoint(tiny_run, tmp_path, capsys):
    out = tmp_path / "sweep"
    agent = Path(shutil.copytree(tiny_run, out / "Pendulum-v1" / "top-td3" / "seed_0"))
    marker = tmp_path / "pwned"
    plant(agent / "checkpoints" / "step_60.pt", marker)
    before = snapshot(out)
    argv = ["sweep", *PENDULUM_TOP_TD3, "--total-steps", "90", "--seeds", "0", "--out", str(out),
            "--dry-run", "--no-calibrate"]
    capsys.readouterr()
    assert main(argv) == 2
    one_error_line(capsys.readouterr().err, "step_60.pt", "could run code")
    assert not marker.exists() and snapshot(out) == before


@pytest.mark.parametrize("damage", ["truncated", "not a zip", "another format"])
def test_evaluate_names_a_damaged_model(run, capsys, damage):
    model = run / "final_model.pt"
    if damage == "truncated":
        model.write_bytes(model.read_bytes()[:300])
    elif damage == "not a zip":
        model.write_bytes(b"\x80\x04not a model")
    else:
        torch.save({"format": "ctoprl-model-0", "actor": [torch.zeros(1)]}, model)
    capsys.readouterr()
    assert main(["evaluate", str(run)]) == 2
    line = one_error_line(capsys.readouterr().err, f"model {str(model)!r}")
    assert ("corrupt" in line) if damage != "another format" else ("not a" in line)


# --------------------------------------------------------------------------- old configs
def _strip_bandit_decay(run: Path) -> None:
    """Make the run look as one saved before the option existed."""
    path = run / "config.json"
    meta = json.loads(path.read_text())
    del meta["config"]["bandit_decay"]
    path.write_text(json.dumps(meta))
    for _, step_file in ckpt.list_checkpoints(run):
        payload = ckpt.read_checkpoint(step_file, mmap=False)
        del payload["config"]["bandit_decay"]
        ckpt.write_checkpoint(step_file, payload)


def test_run_without_bandit_decay_resumes_with_the_decay_it_used(run, capsys):
    _strip_bandit_decay(run)
    config = load_run_config(run)
    assert (config.bandit_lr, config.bandit_decay) == (0.2, 0.8)  # 1 - lr, as it ran
    trainer = Trainer.resumed([config], [run], progress=False, tensorboard=False)
    assert trainer.env_step == 60 and trainer.agents[0].controller.decay == 0.8
    del trainer
    # another decay is refused as any other change; the same one, or none, resumes
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--bandit-decay", "0.9", "--no-progress"]) == 2
    one_error_line(capsys.readouterr().err, "--bandit-decay (0.8 in the run, 0.9 now)")
    assert main(["train", "--resume", str(run), "--total-steps", "90", "--no-progress"]) == 0
    saved = json.loads((run / "config.json").read_text())["config"]
    assert saved["total_steps"] == 90 and saved["bandit_decay"] == 0.8
    assert ckpt.list_checkpoints(run)[0][0] == 90


def test_resume_refuses_another_bandit_decay(run, capsys):
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--bandit-decay", "0.5", "--no-progress"]) == 2
    one_error_line(capsys.readouterr().err, "--bandit-decay (0.8 in the run, 0.5 now)")


def test_sweep_identity_fills_in_an_old_bandit_decay():
    new = TrainConfig(algo="top-td3", bandit_lr=0.2).resolved()
    saved = new.to_dict()
    del saved["bandit_decay"]
    assert differences(saved, new, IDENTITY_FIELDS) == [
        "--bandit-decay (0.8 in the run, 0.9 now)"]
    saved["bandit_lr"] = 0.1  # a default run: 1 - 0.1 is the new default, 0.9
    assert differences(saved, TrainConfig(algo="top-td3").resolved(), IDENTITY_FIELDS) == []
