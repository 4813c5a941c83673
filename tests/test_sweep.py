"""``ctoprl sweep``: input checks, planning, the local and Ray backends, and reruns.

The end-to-end tests run real sweeps of a tiny grid (td3 and ctop x Hopper-v5 x seeds
0-1, 800 env steps, 8-unit networks, batch 8, eager) as ``python -m ctoprl sweep`` subprocesses,
and compare every run's evals.csv (without its wall-clock column) and episodes.csv with
those of one uninterrupted local sweep: CPU results are deterministic for a fixed thread
count, and the sweep fixes the threads of every stack.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from ctoprl import sweep as sweep_mod
from ctoprl.cli import main
from ctoprl.cli.sweep import add_sweep_parser, grid_spec
from ctoprl.config import ConfigError, TrainConfig
from ctoprl.hardware import describe
from ctoprl.runs import locks, resume
from ctoprl.storage import checkpoints as ckpt
from tests.helpers import ROOT, ForkedCli, forked_run, pythonpath_env

PY = sys.executable
RUNS = ("td3/seed_0", "td3/seed_1", "ctop/seed_0", "ctop/seed_1")
TOTAL = 800
TINY = ["--algos", "td3,ctop", "--envs", "Hopper-v5", "--seeds", "0-1",
        "--total-steps", str(TOTAL), "--random-steps", "200", "--learning-starts", "200",
        "--actor-hidden", "8", "--critic-hidden", "8", "--n-quantiles", "3",
        "--batch-size", "8", "--no-compile", "--eval-episodes", "1", "--eval-every", "400",
        "--checkpoint-every", "400", "--processes", "2", "--threads", "1", "--no-progress"]
SWEEP_TIMEOUT = 300


def _env() -> dict[str, str]:
    env = pythonpath_env()
    # Ray on loopback only: one node whose address is 127.0.0.1; no usage reports.
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    env["RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S"] = "0"  # a fast teardown of the test head
    return env


def sweep_args(out: Path, *extra: str) -> list[str]:
    return ["sweep", *TINY, "--no-calibrate", "--out", str(out), *extra]


def sweep_cmd(out: Path, *extra: str) -> list[str]:
    return [PY, "-m", "ctoprl", *sweep_args(out, *extra)]


def run_sweep(out: Path, *extra: str) -> subprocess.CompletedProcess:
    """The tiny local sweep in a real process (forked from the preloaded forkserver)."""
    proc = forked_run(*sweep_args(out, *extra), env=_env(), timeout=SWEEP_TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def rows(path: Path, drop: tuple[str, ...] = ()) -> list[list[str]]:
    with path.open(newline="") as f:
        table = list(csv.reader(f))
    keep = [i for i, name in enumerate(table[0]) if name not in drop]
    return [[r[i] for i in keep] for r in table]


def assert_same_results(a: Path, b: Path) -> None:
    for run in RUNS:
        ra, rb = a / "Hopper-v5" / run, b / "Hopper-v5" / run
        assert rows(ra / "evals.csv", ("wall_s",)) == rows(rb / "evals.csv", ("wall_s",)), run
        assert rows(ra / "episodes.csv") == rows(rb / "episodes.csv"), run


def assert_complete(root: Path) -> None:
    for run in RUNS:
        d = root / "Hopper-v5" / run
        status = json.loads((d / "status.json").read_text())
        assert status["state"] == "finished" and status["env_step"] == TOTAL, (run, status)
        assert (d / "final_model.pt").is_file() and (d / "config.json").is_file()
        evals = rows(d / "evals.csv")
        assert [r[0] for r in evals[1:]] == ["400", "800"], run


def parse(argv: list[str]) -> argparse.Namespace:
    """The sweep's options, parsed as the command line does."""
    return add_sweep_parser(argparse.ArgumentParser().add_subparsers()).parse_args(argv)


def statuses(root: Path) -> dict[str, dict]:
    out = {}
    for run in RUNS:
        path = root / "Hopper-v5" / run / "status.json"
        if path.is_file():
            out[run] = json.loads(path.read_text())
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, str]:
    """One uninterrupted local sweep of the tiny grid."""
    out = tmp_path_factory.mktemp("reference") / "sweep"
    proc = run_sweep(out)
    return out, proc.stdout


# ---------------------------------------------------------------------------
# Input checks: one line, exit code 2, nothing written


@pytest.mark.parametrize("change, message", [
    (["--envs", "Hoper-v5"], "unknown env id 'Hoper-v5'"),
    (["--algos", "td3,dqn"], "unknown algorithm 'dqn'"),
    (["--seeds", "3-1"], "--seeds"),
    (["--seeds", "0,x"], "--seeds"),
    (["--total-steps", "0"], "--total-steps must be a positive integer"),
    (["--total-steps", "-5"], "--total-steps must be a positive integer"),
    (["--processes", "0"], "--processes must be at least 1"),
    (["--algos", "td3,td3"], "--algos repeats td3"),
    (["--ray-address", "127.0.0.1:1"], "--ray-address needs --backend ray"),
])
def test_bad_input_is_one_line_error(tmp_path, capsys, change, message):
    args = list(TINY)
    for i in range(0, len(change), 2):
        if change[i] in args:
            args[args.index(change[i]) + 1] = change[i + 1]
        else:
            args += change[i:i + 2]
    out = tmp_path / "out"
    assert main(["sweep", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ctoprl: error:") and message in err and "\n" not in err, err
    assert not out.exists()


def test_ray_backend_without_ray_is_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "out"
    assert main(["sweep", *TINY, "--out", str(out), "--backend", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "ctoprl: error: --backend ray needs Ray: pip install 'ctoprl[ray]'"
    assert not out.exists()


def test_unreachable_ray_cluster_is_one_line_error(tmp_path, capsys):
    pytest.importorskip("ray")
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there
    out = tmp_path / "out"
    assert main(["sweep", *TINY, "--out", str(out), "--backend", "ray",
                 "--ray-address", address]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"ctoprl: error: cannot reach the Ray cluster at '{address}'")
    assert "\n" not in err and not out.exists()


# ---------------------------------------------------------------------------
# Planning, the estimate and --dry-run


def test_dry_run_prints_plan_and_calibrated_estimate_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", *TINY, "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "4 run(s), 800 env steps each" in text and "runs: 4 new" in text
    assert "2 stack(s) at once, 1 thread(s) each" in text
    assert "stacks: 4 to run" in text
    assert "calibration (this machine): " in text and "ms/update (eager, 1 thread(s))" in text
    assert f"  calibrated on: {describe('cpu')}\n" in text  # which CPU the estimate is from
    assert "estimate: " in text and "wall time" in text
    assert not out.exists()


def test_table1_preset_is_the_paper_grid(tmp_path, capsys):
    out = tmp_path / "t1"
    assert main(["sweep", "--preset", "table1", "--out", str(out), "--dry-run",
                 "--no-calibrate", "--processes", "2"]) == 0
    text = capsys.readouterr().out
    assert "3 algorithm(s) x 3 env(s) x 5 seed(s) = 45 run(s), 1000000 env steps each" in text
    assert "runs: 45 new" in text
    # Each env's TD3 group (5 seeds) and TOP group (10 agents) split over 2 workers.
    assert "stacks: 12 to run" in text
    assert not out.exists()
    grid = sweep_mod.build_grid(grid_spec(parse(["--preset", "table1", "--algos", "ctop",
                                       "--total-steps", "5000"])))
    assert grid.algos == ["ctop"] and grid.seeds == [0, 1, 2, 3, 4]
    assert {c.total_steps for c in grid.configs} == {5000}
    assert grid.out == (Path.cwd() / "results" / "table1").resolve()


def test_makespan_and_cost_model():
    assert sweep_mod.makespan([4, 3, 3, 2], 2) == 6
    assert sweep_mod.makespan([5], 3) == 5
    assert sweep_mod.makespan([], 2) == 0
    c = TrainConfig(algo="td3", env="Hopper-v5", total_steps=10_000, random_steps=2000,
                    learning_starts=2000, eval_every=5000, eval_episodes=2,
                    compile=False).resolved()
    rates = sweep_mod.CalibrationRates(n=2, env={"Hopper-v5": (1e-4, 1000)}, add_s=1e-5,
                                       act_s=2e-4, update_s=1e-2, eval_act_s=3e-4,
                                       warm_s=30.0)
    # 1 agent: 10k env steps + 8001 updates + 2 evals of 1000 steps; no actor calls, as
    # every policy step's action comes from the update before it.
    want = (10_000 * (1e-4 + 1e-5) + 8001 * 1e-2 / 2
            + 2 * 1000 * (3e-4 / 2 + 2 * 1e-4) + sweep_mod.STARTUP_S)
    assert sweep_mod.job_seconds(c, 1, rates) == pytest.approx(want)
    # From a checkpoint at 6000: 4000 steps, one evaluation (at 10000) left.
    want = (4000 * (1e-4 + 1e-5) + 4000 * 1e-2 / 2
            + 1 * 1000 * (3e-4 / 2 + 2 * 1e-4) + sweep_mod.STARTUP_S)
    assert sweep_mod.job_seconds(c, 1, rates, start=6000) == pytest.approx(want)
    assert sweep_mod.job_seconds(c, 1, rates, start=10_000) == 0.0
    # Policy steps before the first update (1000 .. 2999) call the actor: 2000 calls.
    early = replace(c, random_steps=1000, learning_starts=3000)
    want = (10_000 * (1e-4 + 1e-5) + 2000 * 2e-4 / 2 + 7001 * 1e-2 / 2
            + 2 * 1000 * (3e-4 / 2 + 2 * 1e-4) + sweep_mod.STARTUP_S)
    assert sweep_mod.job_seconds(early, 1, rates) == pytest.approx(want)


def _fake_run(d: Path, config: TrainConfig, state: str, step: int) -> None:
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"config": config.to_dict()}))
    (d / "status.json").write_text(json.dumps(
        {"state": state, "env_step": step, "total_steps": config.total_steps, "message": "",
         "pid": 0}))


def test_plan_groups_resumes_by_checkpoint_step(tmp_path, monkeypatch):
    """One stack of 4 ctop agents: two killed after checkpoint 200, one interrupted after
    checkpoint 400, one finished: the first two resume together, the third alone, the
    fourth is skipped."""
    grid = sweep_mod.build_grid(grid_spec(parse([*TINY, "--algos", "ctop", "--seeds", "0-3",
                                       "--processes", "1", "--out", str(tmp_path)])))
    steps = {0: 200, 1: 200, 2: 400}
    for c, d in zip(grid.configs, grid.run_dirs):
        state = {0: "running", 1: "interrupted", 2: "interrupted", 3: "finished"}[c.seed]
        _fake_run(d, c, state, TOTAL if c.seed == 3 else steps[c.seed] + 7)
    monkeypatch.setattr(resume, "latest_checkpoint",
                        lambda d, warn=None: (steps[int(d.name[5:])], d)
                        if int(d.name[5:]) in steps else None)
    plan = sweep_mod.make_plan(grid, sweep_mod.Resources("local", 2), processes=1)
    assert [r.disposition for r in plan.runs] == ["resume", "resume", "resume", "skip"]
    jobs = sorted(([c.seed for c in j.configs], j.disposition, j.step) for j in plan.jobs)
    assert jobs == [([0, 1], "resume", 200), ([2], "resume", 400)]
    # A run with other hyperparameters is refused, naming the option.
    other = sweep_mod.build_grid(grid_spec(parse([*TINY, "--algos", "ctop", "--seeds", "0-3",
                                        "--batch-size", "64", "--out", str(tmp_path)])))
    with pytest.raises(ConfigError, match="--batch-size \\(8 in the run, 64 now\\)"):
        sweep_mod.make_plan(other, sweep_mod.Resources("local", 2))


def test_config_file_options_and_their_precedence(tmp_path, capsys):
    """--config applies to every run; its total_steps beats the preset's, the line beats it."""
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("total_steps: 900\nbatch_size: 16\nactor_hidden: 32,32\n"
                   "critic_hidden: 32,32\nlearning_starts: 100\n")
    grid = sweep_mod.build_grid(grid_spec(parse(["--preset", "table1", "--config", str(cfg),
                                       "--batch-size", "8", "--out", str(tmp_path / "o")])))
    assert len(grid.configs) == 45
    assert {(c.total_steps, c.batch_size, c.actor_hidden) for c in grid.configs} == {
        (900, 8, "32,32")}
    assert main(["sweep", "--config", str(cfg), "--algos", "td3", "--seeds", "0",
                 "--learning-starts", "-1", "--out", str(tmp_path / "o"), "--dry-run"]) == 2
    assert "--learning-starts must be >= 0" in capsys.readouterr().err


def test_locks_keep_two_sweeps_off_one_folder(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    fd = locks.try_lock(run / locks.RUN_LOCK)  # as a worker training the run
    try:
        assert locks.locked(run / locks.RUN_LOCK)
        with pytest.raises(ConfigError, match="being trained by another process"):
            locks.wait_for_run_locks([run], timeout=0.3, say=lambda text: None)
    finally:
        locks.release(fd)
    assert not locks.locked(run / locks.RUN_LOCK)
    locks.wait_for_run_locks([run, tmp_path / "not-there"], timeout=0.3)
    out = tmp_path / "out"
    out.mkdir()
    fd = locks.try_lock(out / locks.SWEEP_LOCK)  # as another sweep's driver
    try:
        assert main(["sweep", *TINY, "--out", str(out), "--no-calibrate"]) == 2
        assert f"another sweep is running into '{out}'" in capsys.readouterr().err
    finally:
        locks.release(fd)


# ---------------------------------------------------------------------------
# Real sweeps


@pytest.mark.slow
def test_local_sweep_completes_and_rerun_skips(reference, capsys):
    out, stdout = reference
    assert_complete(out)
    for run in ("td3 0", "td3 1", "ctop 0", "ctop 1"):
        assert f"start Hopper-v5 [{run}] (1 agent(s), 1 thread(s), new)" in stdout
    finals = {run: rows(out / "Hopper-v5" / run / "evals.csv")[-1][1] for run in RUNS}
    for run, final in finals.items():
        algo, seed = run.split("/seed_")
        assert f"{algo} seed {seed} {float(final):.1f}" in stdout
    assert "4 run(s) finished, 0 failed" in stdout
    before = {run: (out / "Hopper-v5" / run / "evals.csv").read_bytes() for run in RUNS}
    assert main(["sweep", *TINY, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "runs: 4 finished (skipped)" in text and "nothing to do" in text
    assert before == {run: (out / "Hopper-v5" / run / "evals.csv").read_bytes() for run in RUNS}


@pytest.mark.slow
def test_failed_and_checkpointless_runs_are_redone(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "sweep"
    shutil.copytree(ref, out)
    failed = out / "Hopper-v5" / "ctop" / "seed_1"
    status = json.loads((failed / "status.json").read_text())
    status.update(state="failed", message="critic loss diverged")
    (failed / "status.json").write_text(json.dumps(status))
    lost = out / "Hopper-v5" / "td3" / "seed_0"
    status = json.loads((lost / "status.json").read_text())
    status.update(state="interrupted", env_step=600)
    (lost / "status.json").write_text(json.dumps(status))
    shutil.rmtree(lost / "checkpoints")
    proc = run_sweep(out)
    assert "runs: 2 finished (skipped), 2 to redo" in proc.stdout
    assert "redo: Hopper-v5/ctop/seed_1 (failed: critic loss diverged)" in proc.stdout
    assert "redo: Hopper-v5/td3/seed_0 (interrupted, no checkpoint)" in proc.stdout
    assert_complete(out)
    assert_same_results(out, ref)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL],
                         ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_interrupted_sweep_resumes_to_the_same_results(reference, tmp_path, sig):
    """Stopped (SIGINT, SIGTERM) or killed (SIGKILL), the sweep's workers get SIGTERM:
    each checkpoints the env step its stack has reached, and a rerun resumes there."""
    ref, _ = reference
    out = tmp_path / "sweep"
    proc = ForkedCli(sweep_args(out), _env())
    deadline = time.monotonic() + SWEEP_TIMEOUT
    # Signal once a stack has completed its periodic checkpoint at step 400 (its status.json
    # says so last, after the checkpoint files and the pruning), so that the stop lands
    # between periodic checkpoints: step_400.pt alone appears while that checkpoint is still
    # being written, and a stop then is (rightly) taken at step 400.
    while not any(s.get("checkpoint_step") == 400 for s in statuses(out).values()):
        assert proc.poll() is None, "".join(proc.communicate())
        assert time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(sig)
    log = "".join(proc.communicate(timeout=120))
    assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 130), log
    if sig != signal.SIGKILL:
        assert "interrupted after" in log and "Run the same command again" in log
    # The workers stop too (SIGTERM from the sweep, or on its death): none is left writing.
    pids = {s.get("pid") for s in statuses(out).values()}
    deadline = time.monotonic() + 60
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in pids)
    left = statuses(out)
    assert any(s["state"] != "finished" for s in left.values()) or len(left) < len(RUNS)
    assert all(s["state"] in ("interrupted", "finished") for s in left.values()), left
    stopped = {run: s["env_step"] for run, s in left.items() if s["state"] == "interrupted"}
    assert stopped, left
    for run, step in stopped.items():
        assert left[run]["message"] == (f"stopped by SIGTERM at env step {step}; run the "
                                        "same ctoprl sweep command again to resume")
        found = ckpt.list_checkpoints(out / "Hopper-v5" / run)
        assert (found[0][0] if found else 0) == step, (run, found)
    assert any(step % 400 for step in stopped.values()), stopped  # not only periodic ones

    rerun = run_sweep(out)
    for run, step in stopped.items():
        assert (f"resume at step {step}: Hopper-v5/{run} (interrupted)" if step else
                f"redo: Hopper-v5/{run} (interrupted, no checkpoint)") in rerun.stdout
    assert_complete(out)
    assert_same_results(out, ref)


def _alive(pid) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except OSError:
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A real Ray head on 127.0.0.1 with 2 CPUs and token authentication (Ray's default
    from 2.61), started and stopped by the test. Its token is generated into a temporary
    folder and reaches the head and the sweeps through RAY_AUTH_TOKEN_PATH, so the user's
    ~/.ray is never read or written."""
    pytest.importorskip("ray")
    tmp_path = tmp_path_factory.mktemp("ray")
    token = tmp_path / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    user_token = Path.home() / ".ray" / "auth_token"
    had_user_token = user_token.exists()
    ray_bin = Path(PY).with_name("ray")
    port = _free_port()
    log = (tmp_path / "ray.log").open("w")
    head = subprocess.Popen(
        [str(ray_bin), "start", "--head", "--node-ip-address", "127.0.0.1",
         "--port", str(port), "--num-cpus", "2", "--num-gpus", "0",
         "--include-dashboard", "false", "--disable-usage-stats", "--block"],
        stdout=log, stderr=subprocess.STDOUT, env=_ray_env(token), start_new_session=True,
        cwd=tmp_path)
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in (tmp_path / "ray.log").read_text():
            assert head.poll() is None, (tmp_path / "ray.log").read_text()
            assert time.monotonic() < deadline, "the Ray head did not start"
            time.sleep(0.3)
        yield address, token
    finally:
        for sig, wait in ((signal.SIGTERM, 40), (signal.SIGKILL, 10)):
            if head.poll() is not None:
                break
            os.killpg(head.pid, sig)  # the head and the processes it started
            try:
                head.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                pass
        log.close()
    assert user_token.exists() == had_user_token, "the test touched ~/.ray/auth_token"


def _ray_env(token: Path | None, home: Path | None = None) -> dict[str, str]:
    """The environment of a Ray head or sweep: token authentication on, with ``token``
    (None: no token at all, in a ``home`` that has no ~/.ray)."""
    env = _env()
    env["RAY_AUTH_MODE"] = "token"
    env.pop("RAY_AUTH_TOKEN", None)
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    if token is not None:
        env["RAY_AUTH_TOKEN_PATH"] = str(token)
    if home is not None:
        env["HOME"] = str(home)
    return env


@pytest.mark.slow
def test_ray_sweep_matches_local(reference, ray_cluster, tmp_path):
    ref, _ = reference
    address, token = ray_cluster
    out = tmp_path / "sweep"
    proc = subprocess.run(sweep_cmd(out, "--backend", "ray", "--ray-address", address),
                          capture_output=True, text=True, env=_ray_env(token),
                          timeout=SWEEP_TIMEOUT, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "backend: ray (Ray cluster, 2 CPU(s), 0 GPU(s), 1 node(s))" in proc.stdout
    assert "2 stack(s) at once, 1 thread(s) each" in proc.stdout
    assert "4 run(s) finished, 0 failed" in proc.stdout
    assert_complete(out)
    assert_same_results(out, ref)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["no token", "wrong token"])
def test_ray_cluster_refusing_the_token_is_one_line_error(ray_cluster, tmp_path, case):
    address, _ = ray_cluster
    home = tmp_path / "home"  # no ~/.ray/auth_token there
    home.mkdir()
    token = None
    if case == "wrong token":
        token = tmp_path / "wrong_token"
        token.write_text(secrets.token_hex(32))
    out = tmp_path / "sweep"
    proc = subprocess.run(sweep_cmd(out, "--backend", "ray", "--ray-address", address),
                          capture_output=True, text=True, env=_ray_env(token, home),
                          timeout=SWEEP_TIMEOUT, cwd=ROOT)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("ctoprl: error:")]
    problem = ("rejected this machine's authentication token" if token else
               "requires an authentication token and this machine has none")
    assert errors == [f"ctoprl: error: the Ray cluster at {address!r} {problem}: copy the "
                      "head's token (`ray get-auth-token` on the head node) to "
                      "~/.ray/auth_token here, or point RAY_AUTH_TOKEN_PATH at a file "
                      "holding it"], proc.stderr
    assert not out.exists()
