"""Weights & Biases tracking (``--wandb``), for real: offline W&B runs read back.

Every W&B run here is offline (``WANDB_MODE=offline``) in a fresh process whose home, W&B
cache, config and data folders lie in the test's temporary folder. The test reads the
``.wandb`` file W&B wrote (its record log: a 7-byte header, then 32 KiB blocks of records
with a CRC-32, as LevelDB's log) into protobuf ``Record`` messages and compares what W&B
holds with the CSV files, the record.
"""

from __future__ import annotations

import csv
import json
import math
import os
import struct
import subprocess
import sys
import types
import zlib
from pathlib import Path

import pytest

from ctoprl.cli import main
from ctoprl.config import TrainConfig
from ctoprl.storage.logs import RunLogger
from ctoprl.storage.tracking import Tracking, WandbRun, run_names, wandb_installed
from tests.helpers import PENDULUM_SHORT_EPISODES, make_grid, one_error_line, pythonpath_env

# wandb's own import (for its protobuf classes) warns about an OpenTelemetry rename
pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry._logs module is deprecated")
needs_wandb = pytest.mark.skipif(not wandb_installed(), reason="needs ctoprl[wandb]")
INSTALL = "--wandb needs the wandb package: pip install 'ctoprl[wandb]'"


# --------------------------------------------------------------------------- helpers
def offline_env(tmp_path: Path, wandb_dir: bool = True) -> dict[str, str]:
    """An environment in which W&B runs offline and writes nothing outside ``tmp_path``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_")}
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    env.update(HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_CACHE_HOME=str(home / ".cache"), WANDB_MODE="offline", WANDB_SILENT="true",
               WANDB_CACHE_DIR=str(tmp_path / "wb-cache"),
               WANDB_CONFIG_DIR=str(tmp_path / "wb-config"),
               WANDB_DATA_DIR=str(tmp_path / "wb-data"))
    if wandb_dir:
        env["WANDB_DIR"] = str(tmp_path / "wb")
    return pythonpath_env(env)


def ctoprl(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess:
    cwd.mkdir(exist_ok=True)
    proc = subprocess.run([sys.executable, "-m", "ctoprl", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


IN_TURN = """
import json, sys
from ctoprl.cli import main
for argv in json.loads(sys.argv[1]):
    code = main(argv)
    if code:
        sys.exit(code)
"""


def ctoprl_in_turn(argvs: list[list[str]], env: dict[str, str], cwd: Path) -> None:
    """Each ``ctoprl ARGV`` in turn, in one fresh process (one interpreter and one W&B
    service for them all); every one exits 0."""
    cwd.mkdir(exist_ok=True)
    proc = subprocess.run([sys.executable, "-c", IN_TURN, json.dumps(argvs)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def wandb_records(path: Path):
    """The protobuf records of a ``.wandb`` file, checksums checked."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert struct.unpack("<4sHB", data[:7]) == (b":W&B", 0xBEE1, 0)
    block, i, parts = 32768, 7, b""
    while i + 7 <= len(data):
        if block - i % block < 7:  # no room for a header: the block's rest is padding
            i += block - i % block
            continue
        crc, length, kind = struct.unpack("<IHB", data[i:i + 7])
        chunk = data[i + 7:i + 7 + length]
        assert zlib.crc32(chunk, zlib.crc32(bytes([kind]))) == crc, f"bad checksum at {i}"
        i += 7 + length
        parts = chunk if kind in (1, 2) else parts + chunk  # full/first, middle/last
        if kind in (1, 4):
            record = pb.Record()
            record.ParseFromString(parts)
            yield record


class OfflineRun:
    """What one offline W&B run holds: its run record, config, history and summary."""

    def __init__(self, path: Path):
        self.path = path
        self.run, self.config, self.history, self.summary, self.exit = None, {}, [], {}, None
        for r in wandb_records(path):
            kind = r.WhichOneof("record_type")
            if kind == "run":
                self.run = r.run
                self.config.update(self._items(r.run.config.update))
            elif kind == "config":
                self.config.update(self._items(r.config.update))
            elif kind == "history":
                self.history.append(self._items(r.history.item))
            elif kind == "summary":
                self.summary.update(self._items(r.summary.update))
            elif kind == "exit":
                self.exit = r.exit.exit_code

    @staticmethod
    def _items(items) -> dict:
        return {it.key or "/".join(it.nested_key): json.loads(it.value_json) for it in items}

    def rows(self, prefix: str) -> dict[int, dict]:
        """env step -> the ``<prefix>/*`` values logged at it (one W&B row each)."""
        found = {}
        for row in self.history:
            values = {k.split("/", 1)[1]: v for k, v in row.items()
                      if k.startswith(prefix + "/")}
            if values:
                assert row["env_step"] not in found, f"{prefix} twice at {row['env_step']}"
                found[row["env_step"]] = values
        return found


def offline_runs(wandb_dir: Path, run_id: str) -> list[OfflineRun]:
    """The offline runs of W&B id ``run_id`` below ``wandb_dir``, oldest first."""
    files = sorted(wandb_dir.glob(f"wandb/offline-run-*-{run_id}*/run-{run_id}.wandb"))
    return [OfflineRun(f) for f in files]


def csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def same(logged, written: str) -> bool:
    """A W&B value equals a CSV cell (floats exactly, as the CSV's repr round-trips)."""
    value = float(written)
    return math.isnan(logged) if math.isnan(value) else float(logged) == value


def assert_rows_match(logged: dict[int, dict], path: Path, skip=("env_step",)) -> None:
    rows = csv_rows(path)
    assert sorted(logged) == [int(r["env_step"]) for r in rows], path
    for r in rows:
        values = logged[int(r["env_step"])]
        # an empty cell (q_bias before the learning clock) is a scalar not logged
        assert set(values) == {k for k, v in r.items() if v != ""} - set(skip), path
        bad = {k: (values[k], r[k]) for k in values if not same(values[k], r[k])}
        assert not bad, (path, bad)


def no_wandb_files_in_home(env: dict[str, str]) -> None:
    home = Path(env["HOME"])
    assert [p for p in home.rglob("*") if "wandb" in p.name.lower()] == []


# --------------------------------------------------------------------------- the real thing
@needs_wandb
@pytest.mark.slow
def test_train_logs_evals_episodes_and_train_scalars_to_offline_wandb(tmp_path):
    """cTOP and TOP-TD3 as one stack (two W&B runs in one process), the W&B files in each
    run folder: W&B holds every evals.csv, episodes.csv and train.csv value at its env step,
    beta and the bandit's arm probabilities among them, and the resolved config."""
    env = offline_env(tmp_path, wandb_dir=False)
    out, cwd = tmp_path / "out", tmp_path / "cwd"
    # --wandb-project and --wandb-tags imply --wandb
    ctoprl(["train", *PENDULUM_SHORT_EPISODES, "--algo", "ctop,top-td3", "--seeds", "0",
            "--processes", "1", "--total-steps", "200", "--wandb-project", "ctoprl-test",
            "--wandb-tags", "smoke,ci,smoke", "--out", str(out)], env, cwd)
    for algo, extra in (("ctop", {"beta", "beta_bar", "delta", "feedback_norm", "grad"}),
                        ("top-td3", {"beta", "arm", "p_0", "p_1"})):
        run_dir = out / "Pendulum-v1" / algo / "seed_0"
        run_id = json.loads((run_dir / "wandb_run.json").read_text())["id"]
        (run,) = offline_runs(run_dir, run_id)
        assert run.run.run_id == run_id and run.run.project == "ctoprl-test"
        assert run.run.display_name == f"Pendulum-v1/{algo}/seed_0"
        assert run.run.run_group == "out" and run.run.job_type == "train"
        assert list(run.run.tags) == ["smoke", "ci"]
        saved = json.loads((run_dir / "config.json").read_text())
        assert {k: run.config[k] for k in saved["config"]} == saved["config"]
        assert run.config["obs_dim"] == 3 and run.config["act_dim"] == 1
        assert_rows_match(run.rows("eval"), run_dir / "evals.csv")
        episodes = run.rows("episode")
        assert len(episodes) == 8 and extra <= set(next(iter(episodes.values())))
        assert_rows_match(episodes, run_dir / "episodes.csv", skip=("env_step", "episode"))
        assert_rows_match(run.rows("train"), run_dir / "train.csv")
        assert run.summary["state"] == "finished" and run.exit == 0
        # beta and (TOP-TD3) the arm probabilities moved: logged, not constants
        assert len({v["beta_bar" if algo == "ctop" else "p_0"] for v in episodes.values()}) > 1
    assert list(cwd.iterdir()) == []  # nothing in the working folder
    no_wandb_files_in_home(env)


@needs_wandb
@pytest.mark.slow
def test_a_resume_continues_the_same_wandb_run(tmp_path):
    """Extending a tracked run keeps tracking it (the saved config says --wandb) under the
    same W&B id; offline that is a second offline run of that id, which holds the rows the
    resume wrote. With WANDB_DIR set, W&B writes there and not into the run folder. The
    learner is cTOP-SAC (the first test's are the TD3 family's): its train.csv's alpha and
    entropy reach W&B too."""
    env = offline_env(tmp_path)
    run_dir, cwd = tmp_path / "solo", tmp_path / "cwd"
    ctoprl_in_turn([["train", *PENDULUM_SHORT_EPISODES, "--algo", "ctop-sac", "--total-steps",
                     "100", "--wandb", "--out", str(run_dir)],
                    ["train", "--resume", str(run_dir), "--total-steps", "200",
                     "--no-progress"]], env, cwd)
    run_id = json.loads((run_dir / "wandb_run.json").read_text())["id"]
    first, second = offline_runs(tmp_path / "wb", run_id)
    assert not (run_dir / "wandb").exists()
    assert first.run.display_name == second.run.display_name == "solo"
    assert first.run.run_group == "" and first.config["total_steps"] == 100
    assert second.config["total_steps"] == 200 and second.config["resumed_at"] == 100
    evals = {**first.rows("eval"), **second.rows("eval")}
    assert sorted(second.rows("eval")) == [200]
    assert_rows_match(evals, run_dir / "evals.csv")
    episodes = {**first.rows("episode"), **second.rows("episode")}
    assert_rows_match(episodes, run_dir / "episodes.csv", skip=("env_step", "episode"))
    assert {"beta", "beta_bar", "grad"} <= set(next(iter(episodes.values())))
    train = {**first.rows("train"), **second.rows("train")}
    assert sorted(second.rows("train")) == [150, 200]
    assert {"alpha", "entropy"} <= set(train[200])
    assert_rows_match(train, run_dir / "train.csv")
    assert second.summary["state"] == "finished"
    no_wandb_files_in_home(env)


@needs_wandb
def test_report_logs_its_tables_and_figures_to_one_wandb_run(tmp_path):
    results = tmp_path / "results"
    make_grid(results, envs=("Hopper-v5",), seeds=3, episodes=True)
    env = offline_env(tmp_path)
    proc = ctoprl(["report", str(results), "--wandb-group", "sweeps", "--bootstrap-reps",
                   "50"], env, tmp_path / "cwd")
    assert "report: wrote" in proc.stdout
    (path,) = (tmp_path / "wb").glob("wandb/offline-run-*/run-*.wandb")
    run = OfflineRun(path)
    assert run.run.job_type == "report" and run.run.run_group == "sweeps"
    assert run.run.display_name == "report results" and run.config["bootstrap_reps"] == 50
    (row,) = run.history
    files = path.parent / "files"
    for name in ("table", "aggregate"):
        assert row[f"{name}/_type"] == "table-file"
        logged = json.loads((files / row[f"{name}/path"]).read_text())
        with (results / f"{name}.csv").open(newline="") as f:
            header, *body = list(csv.reader(f))
        assert logged["columns"] == header and len(logged["data"]) == len(body) > 0
        for got, want in zip(logged["data"], body):
            assert len(got) == len(want) and all(map(cell_matches, got, want)), (got, want)
    pngs = sorted(p.stem for p in results.glob("*.png"))
    assert len(pngs) == 5  # curves, beta, arms, beta_spread (3 cTOP seeds), aggregate
    assert sorted({k.split("/")[1] for k in row if k.startswith("figures/")}) == pngs
    for stem in pngs:
        assert row[f"figures/{stem}/_type"] == "image-file"
        logged = (files / row[f"figures/{stem}/path"]).read_bytes()
        assert logged == (results / f"{stem}.png").read_bytes()
    no_wandb_files_in_home(env)


def cell_matches(got, text: str) -> bool:
    """A wandb.Table cell is the CSV's cell, typed: empty None, true/false, numbers."""
    if got is None or isinstance(got, bool):
        return text == {None: "", True: "true", False: "false"}[got]
    if isinstance(got, (int, float)):
        return float(text) == got
    return got == text


# --------------------------------------------------------------------------- without wandb
def test_wandb_without_the_package_is_one_line_error_before_any_work(tmp_path, capsys,
                                                                      monkeypatch):
    """--wandb (train, sweep), a --wandb-* option (report) without wandb: exit 2, one line
    each, nothing written; and ctoprl trains without wandb."""
    make_grid(tmp_path / "results", envs=("Hopper-v5",), seeds=1)
    before = sorted(p.name for p in (tmp_path / "results").iterdir())
    argvs = [["train", *PENDULUM_SHORT_EPISODES, "--total-steps", "60", "--wandb",
              "--out", str(tmp_path / "a")],
             ["sweep", *PENDULUM_SHORT_EPISODES, "--total-steps", "60", "--wandb",
              "--no-calibrate", "--out", str(tmp_path / "b")],
             ["report", str(tmp_path / "results"), "--wandb-tags", "x"],
             ["train", *PENDULUM_SHORT_EPISODES, "--total-steps", "60",
              "--out", str(tmp_path / "c")]]
    for key in [k for k in os.environ if k.startswith("WANDB_")]:
        monkeypatch.delenv(key)
    for key, value in offline_env(tmp_path).items():
        monkeypatch.setenv(key, value)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed: importing fails
    capsys.readouterr()
    assert [main(argv) for argv in argvs] == [2, 2, 2, 0]
    errors = [line for line in capsys.readouterr().err.splitlines()
              if line.startswith("ctoprl: error")]
    assert len(errors) == 3
    for line in errors:
        one_error_line(line, INSTALL)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == before
    assert (tmp_path / "c" / "evals.csv").is_file()


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("argv, fragment", [
    (["--wandb-tags", ","], "--wandb-tags must be comma-separated tags of 1 to 64 characters"),
    (["--wandb-tags", "a," + "x" * 65], "--wandb-tags must be comma-separated tags"),
    (["--wandb-project", "team/project"], "--wandb-project must be 1 to 128 characters"),
    (["--wandb-group", "g" * 129], "--wandb-group must be 1 to 128 characters"),
])
def test_bad_wandb_options_are_one_line_errors(tmp_path, capsys, argv, fragment):
    out = tmp_path / "out"
    assert main(["train", *PENDULUM_SHORT_EPISODES, "--total-steps", "60", *argv,
                 "--out", str(out)]) == 2
    one_error_line(capsys.readouterr().err, fragment)
    assert not out.exists()
    assert main(["report", str(tmp_path), *argv]) == 2
    one_error_line(capsys.readouterr().err, fragment)


def test_tracking_options_and_names():
    base = TrainConfig()
    assert Tracking.of(base) is None
    assert Tracking.of(TrainConfig(wandb=True)) == Tracking()
    assert Tracking.of(TrainConfig(wandb_tags="a, b,a")) == Tracking(tags=("a", "b"))
    assert Tracking.of(TrainConfig(wandb=False, wandb_project="p")) is None  # --no-wandb
    c = TrainConfig(algo="top-td3", env="Hopper-v5", seed=3)
    assert run_names(Path("res/x/Hopper-v5/top-td3/seed_3"), c) == (
        "Hopper-v5/top-td3/seed_3", "x")
    assert run_names(Path("runs/mine"), c) == ("mine", None)
    assert run_names(Path("res/x/Hopper-v5/ctop/seed_3"), c) == ("seed_3", None)


# --------------------------------------------------------------------------- W&B failing
class FakeRun:
    def __init__(self, fail_log: bool):
        self.fail_log, self.logged, self.finished = fail_log, [], None
        self.summary = {}

    def define_metric(self, *args, **kwargs):
        pass

    def log(self, data):
        if self.fail_log:
            raise ConnectionError("lost\nmore")
        self.logged.append(data)

    def finish(self, exit_code=0):
        self.finished = exit_code


def fake_wandb(init) -> types.ModuleType:
    module = types.ModuleType("wandb")
    module.init, module.Settings = init, (lambda **kw: kw)
    return module


def test_wandb_that_cannot_start_costs_only_the_wandb_copy(monkeypatch, capsys, tmp_path):
    def init(**kwargs):
        raise RuntimeError("no server")

    monkeypatch.setitem(sys.modules, "wandb", fake_wandb(init))
    assert WandbRun.start(Tracking(), tmp_path, "x", {}, "train") is None
    err = capsys.readouterr().err.strip()
    assert err == ("ctoprl: W&B start failed (RuntimeError: no server); going on without "
                   "W&B (the CSV and TensorBoard logs are complete)")


def test_a_failing_wandb_log_leaves_the_csv_logs_whole(monkeypatch, capsys, tmp_path):
    runs = []

    def init(**kwargs):
        runs.append(FakeRun(fail_log=len(runs) == 1))
        assert kwargs["reinit"] == "create_new" and kwargs["id"] == "abc"
        return runs[-1]

    monkeypatch.setitem(sys.modules, "wandb", fake_wandb(init))
    for name in ("good", "bad"):
        logger = RunLogger(tmp_path / name, ("beta",), tensorboard=False)
        logger.tracker = WandbRun.start(Tracking(), tmp_path, name, {}, "train", run_id="abc")
        for step in (10, 20):
            logger.log_episode({"episode": step // 10, "env_step": step, "return": -1.5,
                                "length": 10, "beta": 0.25})
        logger.log_eval({"env_step": 20, "return_mean": 3.0, "return_std": 0.0,
                         "episodes": 1, "wall_s": 1.0})
        logger.close("failed", "boom")
        assert len(csv_rows(tmp_path / name / "episodes.csv")) == 2
        assert len(csv_rows(tmp_path / name / "evals.csv")) == 1
    good, bad = runs
    assert good.logged[0] == {"env_step": 10, "episode/return": -1.5, "episode/length": 10,
                              "episode/beta": 0.25}
    assert len(good.logged) == 3 and good.finished == 1
    assert good.summary == {"state": "failed", "message": "boom"}
    assert bad.logged == [] and bad.finished is None  # given up after its first failure
    assert capsys.readouterr().err.count("ctoprl: W&B log failed (ConnectionError: lost)") == 1
