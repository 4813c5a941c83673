"""Sweeps over any option (``--grid``, a config file's ``grid:``, a preset's variants):
the variants' names and folders, the product and its collapse for options a learner
ignores, the refusals, ``--dry-run``, ``train --grid``, and the report by variant."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from dataclasses import replace
from pathlib import Path

import pytest

from ctoprl import sweep as sweep_mod
from ctoprl.cli import main
from ctoprl.config import NO_BOUND, ConfigError, TrainConfig
from ctoprl.report import (
    build_table,
    collect_runs,
    compute_aggregate,
    figures,
    render_aggregate_md,
    render_markdown,
)
from ctoprl.runs.packing import agent_dir
from ctoprl.storage.tracking import run_names
from ctoprl.variants import (
    inert_fields,
    name_of,
    parse_axis,
    variant_config,
    variant_name,
    variant_record,
)
from tests.helpers import expect_user_error, make_run
from tests.test_sweep import grid_spec, parse

# Pendulum cut to 20-step episodes, 60 env steps, one evaluation at the end: the sweep's
# and train's tiny runs.
TRAIN_OPTIONS = ["--env-kwargs", '{"max_episode_steps": 20}', "--total-steps", "60",
                 "--random-steps", "30", "--learning-starts", "30", "--batch-size", "8",
                 "--actor-hidden", "8", "--critic-hidden", "8",
                 "--n-quantiles", "3", "--eval-every", "60", "--eval-episodes", "1",
                 "--checkpoint-every", "60", "--no-compile", "--threads", "1",
                 "--no-progress"]
TINY = ["--envs", "Pendulum-v1", "--seeds", "0", *TRAIN_OPTIONS, "--processes", "1"]
BASE = TrainConfig(env="Pendulum-v1")


def _hash(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:8]


def grid(*argv: str) -> sweep_mod.Grid:
    return sweep_mod.build_grid(grid_spec(parse([*TINY, "--out", "unused", *argv])))


def cli(*argv: str) -> tuple[int, str]:
    """``ctoprl ARGV`` in this process (its runs in the sweep's worker processes): the exit
    code and what it printed."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(list(argv))
    return code, printed.getvalue()


# --------------------------------------------------------------------------- names


def test_folder_names_are_readable_safe_and_hashed_where_needed():
    assert name_of("ctop", {}) == "ctop"
    assert name_of("ctop", {"spsa_lr": 0.05}) == "ctop-spsa_lr=0.05"
    assert name_of("top-td3", {"n_quantiles": 25, "save_best": True}) == \
        "top-td3-n_quantiles=25-save_best=true"
    assert name_of("ctop", {"beta_min": -1.0}) == "ctop-beta_min=-1.0"
    # commas, parentheses, JSON: their safe characters, then a hash of the value
    assert name_of("td3", {"critic_hidden": "256,256"}) == \
        f"td3-critic_hidden=256_256~{_hash('256,256')}"
    assert name_of("ctop", {"beta_init": "uniform(-1,1)"}) == \
        f"ctop-beta_init=uniform_-1_1~{_hash('uniform(-1,1)')}"
    assert name_of("ctop", {"env_kwargs": "{}"}) == f"ctop-env_kwargs=~{_hash('{}')}"
    # never the same folder for two values: a value with '_' is hashed too
    assert name_of("td3", {"critic_hidden": "256_256"}) != \
        name_of("td3", {"critic_hidden": "256,256"})
    # a name past 120 characters: the algorithm and a hash of every value
    many = {"actor_hidden": "256,256,256,256", "critic_hidden": "256,256,256,256",
            "bandit_arms": "-1,-0.5,0,0.5", "beta_init": "uniform(-1.5,1.5)"}
    assert name_of("ctop", many) == f"ctop-~{_hash(many)}"


def test_a_plain_run_keeps_todays_folder_and_names():
    plain = BASE.resolved()
    assert variant_name(plain) == "ctop"
    assert agent_dir(Path("/o"), plain) == Path("/o/Pendulum-v1/ctop/seed_0")
    assert variant_record(plain) == {"name": "ctop", "algo": "ctop", "values": {}}
    varied = variant_config(BASE, {"algo": "ctop", "spsa_lr": 0.05})
    assert varied.variant == "spsa_lr" and varied.spsa_decay == pytest.approx(0.95)
    assert agent_dir(Path("/o"), varied) == Path("/o/Pendulum-v1/ctop-spsa_lr=0.05/seed_0")
    assert variant_record(varied) == {"name": "ctop-spsa_lr=0.05", "algo": "ctop",
                                      "values": {"spsa_lr": 0.05}}
    run = Path("/o/Pendulum-v1/ctop-spsa_lr=0.05/seed_0")
    assert run_names(run, varied) == ("Pendulum-v1/ctop-spsa_lr=0.05/seed_0", "o")


# --------------------------------------------------------------------------- the inert rule


def test_inert_fields_follow_the_algorithm():
    td3, top, ctop, bias = (replace(BASE, algo=a).resolved()
                            for a in ("td3", "top-td3", "ctop", "ctop-bias"))
    spall = replace(BASE, algo="ctop", spsa_schedule="spall").resolved()
    spsa = {"spsa_lr", "spsa_decay", "spsa_c", "spsa_delta_clip", "spsa_schedule",
            "spsa_sides"}
    spall_only = {"spsa_stability", "spsa_lr_min", "spsa_perturbation"}
    beta_bar = {"beta_init", "beta_min", "beta_max"}
    bandit = {"bandit_arms", "bandit_lr", "bandit_decay"}
    sac_only = {"alpha_lr", "soft_target"}  # the SAC family's temperature and target
    assert inert_fields(td3) == spsa | spall_only | beta_bar | bandit | sac_only | {
        "n_quantiles", "kappa", "sigma_eps", "feedback_window", "bias_lr"}
    assert inert_fields(top) == spsa | spall_only | beta_bar | sac_only | {"bias_lr"}
    assert inert_fields(ctop) == bandit | spall_only | sac_only | {"bias_lr"}
    # spall: no shrinkage rho; Bernoulli Delta by default, so no clip of a normal
    assert inert_fields(spall) == bandit | sac_only | {"bias_lr", "spsa_decay",
                                                       "spsa_delta_clip"}
    assert inert_fields(bias) == spsa | spall_only | bandit | sac_only | {"feedback_window"}


def test_the_product_collapses_where_a_learner_ignores_an_option():
    g = grid("--algos", "td3,top-td3,ctop", "--grid", "spsa_lr=0.05,0.2",
             "--grid", "n_quantiles=3,5")
    assert g.variants == [
        "td3", "top-td3-n_quantiles=3", "top-td3-n_quantiles=5",
        "ctop-n_quantiles=3-spsa_lr=0.05", "ctop-n_quantiles=5-spsa_lr=0.05",
        "ctop-n_quantiles=3-spsa_lr=0.2", "ctop-n_quantiles=5-spsa_lr=0.2"]
    assert len(g.configs) == 7 and not g.plain
    td3 = g.configs[0]  # the base's values where the grid's do not apply
    assert (td3.spsa_lr, td3.n_quantiles, td3.variant) == (0.1, 3, None)
    top = g.configs[1]
    assert (top.spsa_lr, top.spsa_decay, top.variant) == (0.1, 0.9, "n_quantiles")
    # one value: an option of every run, in no name
    one = grid("--algos", "ctop", "--grid", "spsa_c=2", "--grid", "spsa_lr=0.05,0.2")
    assert one.variants == ["ctop-spsa_lr=0.05", "ctop-spsa_lr=0.2"]
    assert {c.spsa_c for c in one.configs} == {2.0}


def test_a_preset_may_list_its_variants(monkeypatch, tmp_path):
    listed = [{"algo": "top-td3"}, {"algo": "ctop"}, {"algo": "ctop", "spsa_lr": 0.2},
              {"algo": "top-td3", "spsa_lr": 0.2}]  # the last is top-td3 again: one run
    monkeypatch.setitem(sweep_mod.PRESETS, "variants-test",
                        {"variants": listed, "envs": "Pendulum-v1", "seeds": "0-1",
                         "total_steps": 60, "out": str(tmp_path / "v")})
    g = sweep_mod.build_grid(grid_spec(parse(["--preset", "variants-test"])))
    assert g.variants == ["top-td3", "ctop", "ctop-spsa_lr=0.2"]
    assert [(variant_name(c), c.seed) for c in g.configs] == [
        ("top-td3", 0), ("top-td3", 1), ("ctop", 0), ("ctop", 1),
        ("ctop-spsa_lr=0.2", 0), ("ctop-spsa_lr=0.2", 1)]
    with_grid = sweep_mod.build_grid(grid_spec(parse(
        ["--preset", "variants-test", "--grid", "spsa_c=1,2"])))
    assert with_grid.variants == ["top-td3", "ctop-spsa_c=1.0", "ctop-spsa_c=2.0",
                                  "ctop-spsa_lr=0.2-spsa_c=1.0", "ctop-spsa_lr=0.2-spsa_c=2.0"]
    with pytest.raises(ConfigError, match="lists its variants; leave --algos out"):
        sweep_mod.build_grid(grid_spec(parse(["--preset", "variants-test", "--algos", "td3"])))
    with pytest.raises(ConfigError, match="--grid spsa_lr: the preset's variants set it"):
        sweep_mod.build_grid(grid_spec(parse(["--preset", "variants-test",
                                              "--grid", "spsa_lr=0.1,0.3"])))


def test_the_beta_preset_lists_the_ways_to_learn_beta():
    preset = sweep_mod.PRESETS["beta"]
    assert preset["variants"] == [
        {"algo": "top-td3"}, {"algo": "ctop"}, {"algo": "ctop", "spsa_schedule": "spall"},
        {"algo": "ctop", "spsa_schedule": "spall", "spsa_sides": 2}, {"algo": "ctop-bias"}]
    assert (preset["envs"], preset["seeds"], preset["total_steps"], preset["out"]) == (
        "Hopper-v5,Walker2d-v5,HalfCheetah-v5", "0-4", 1_000_000, "results/beta")


# --------------------------------------------------------------------------- values


def test_values_with_commas_parentheses_and_json():
    assert parse_axis('critic_hidden=["8,8","16,16"]').values == ("8,8", "16,16")
    assert parse_axis('beta_init=["uniform(-1,1)", 0.5]').values == ("uniform(-1,1)", "0.5")
    kwargs = parse_axis('env_kwargs=[{}, {"max_episode_steps": 50}]').values
    assert kwargs == ("{}", '{"max_episode_steps": 50}')
    assert parse_axis("spsa_lr=0.05, 0.1").values == (0.05, 0.1)
    assert parse_axis("beta_min=none,-1").values == (NO_BOUND, -1.0)  # none: no bound
    assert parse_axis("save-best=true,false").values == (True, False)
    g = grid("--algos", "ctop", "--grid", 'critic_hidden=["8,8","16,16"]',
             "--grid", 'env_kwargs=[{}, {"max_episode_steps": 50}]')
    assert [c.critic_hidden for c in g.configs] == ["8,8", "8,8", "16,16", "16,16"]
    assert [c.env_kwargs for c in g.configs][:2] == ["{}", '{"max_episode_steps": 50}']
    assert len({str(d) for d in g.run_dirs}) == 4


def test_config_file_grid_mapping_and_the_command_line_over_it(tmp_path, capsys):
    cfg = tmp_path / "grid.yaml"
    cfg.write_text("algo: ctop\nspsa_c: 2\ngrid:\n  spsa_lr: [0.05, 0.2]\n"
                   "  critic_hidden: ['8,8', '16,16']\n  bandit_lr: '0.1,0.2'\n")
    g = grid("--config", str(cfg))
    assert g.variants == [f"ctop-critic_hidden=8_8~{_hash('8,8')}-spsa_lr=0.05",
                          f"ctop-critic_hidden=16_16~{_hash('16,16')}-spsa_lr=0.05",
                          f"ctop-critic_hidden=8_8~{_hash('8,8')}-spsa_lr=0.2",
                          f"ctop-critic_hidden=16_16~{_hash('16,16')}-spsa_lr=0.2"]
    assert {c.spsa_c for c in g.configs} == {2.0}  # bandit_lr: cTOP ignores it
    over = grid("--config", str(cfg), "--grid", "spsa_lr=0.3", "--grid", "critic_hidden=8")
    assert over.plain and [(c.spsa_lr, c.critic_hidden) for c in over.configs] == [(0.3, "8")]


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("argv, message", [
    (["--grid", "spsa_rate=0.1,0.2"], "unknown option 'spsa_rate' in --grid"),
    (["--grid", "spsa_lr=-1,0.1"], "--spsa-lr must be positive, got -1.0"),
    (["--grid", "spsa_lr=0.1,abc"], "option 'spsa_lr' in --grid must be float, got 'abc'"),
    (["--grid", "spsa_lr=0.1,0.1"], "--grid spsa_lr repeats 0.1"),
    (["--grid", "spsa_lr=0.1,0.2", "--grid", "spsa-lr=0.3,0.4"], "--grid names spsa_lr twice"),
    (["--grid", "critic_hidden=[\"8,8\",\"0\"]"], "--critic-hidden must be positive integers"),
    (["--grid", "total_steps=30,60"], "total_steps does not change what a run computes"),
    (["--grid", "algo=td3,ctop"], "--grid: give algo values with --algos"),
    (["--grid", "spsa_lr"], "--grid must look like FIELD=V1,V2 or FIELD=[JSON values]"),
    (["--grid", "spsa_lr=[0.1,"], "--grid spsa_lr: cannot read '[0.1,' as a JSON list"),
])
def test_bad_grids_are_one_line_errors_before_any_work(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    capsys.readouterr()
    code = main(["sweep", *TINY, "--algos", "ctop,td3", "--out", str(out), *argv])
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2 and err.startswith("ctoprl: error:"), captured.err
    assert message in err and "\n" not in err, err
    assert not out.exists() and captured.out == ""


def test_train_refuses_a_bad_grid_too(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["train", "--env", "Pendulum-v1", *TRAIN_OPTIONS, "--out", str(out),
                 "--grid", "gamma=2,0.9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "ctoprl: error: --gamma must lie in [0, 1], got 2.0" and not out.exists()


# --------------------------------------------------------------------------- dry run, runs


def test_dry_run_lists_every_variant_and_the_calibrated_cost(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", *TINY, "--algos", "td3,ctop", "--out", str(out), "--dry-run",
                 "--grid", "spsa_lr=0.05,0.2"]) == 0
    text = capsys.readouterr().out
    assert "\nsweep: 3 variant(s) x 1 env(s) x 1 seed(s) = 3 run(s), 60 env steps each" in text
    assert "  variants:\n    td3\n    ctop-spsa_lr=0.05\n    ctop-spsa_lr=0.2\n" in text
    assert "runs: 3 new" in text
    assert "Pendulum-v1 [ctop-spsa_lr=0.05 0 | ctop-spsa_lr=0.2 0]: 2 agent(s)" in text
    assert "ms/update (eager, 1 thread(s))" in text and "estimate: " in text
    assert not out.exists()


@pytest.fixture(scope="module")
def variant_sweep(tmp_path_factory) -> tuple[Path, str]:
    """2 spsa_lr values x cTOP, and TD3 (which ignores them), x seed 0: a real sweep."""
    out = tmp_path_factory.mktemp("grid") / "sweep"
    code, printed = cli("sweep", *TINY, "--algos", "td3,ctop", "--grid", "spsa_lr=0.05,0.2",
                        "--no-calibrate", "--out", str(out))
    assert code == 0, printed
    return out, printed


def test_a_variant_sweep_writes_one_folder_per_variant_and_reruns_skip(variant_sweep):
    out, _ = variant_sweep
    names = sorted(p.name for p in (out / "Pendulum-v1").iterdir())
    assert names == ["ctop-spsa_lr=0.05", "ctop-spsa_lr=0.2", "td3"]
    saved = json.loads((out / "Pendulum-v1/ctop-spsa_lr=0.2/seed_0/config.json").read_text())
    assert saved["variant"] == {"name": "ctop-spsa_lr=0.2", "algo": "ctop",
                                "values": {"spsa_lr": 0.2}}
    assert saved["config"]["variant"] == "spsa_lr" and saved["config"]["spsa_decay"] == 0.8
    td3 = json.loads((out / "Pendulum-v1/td3/seed_0/config.json").read_text())
    assert td3["variant"]["name"] == "td3" and td3["config"]["spsa_lr"] == 0.1
    code, printed = cli("sweep", *TINY, "--algos", "td3,ctop", "--grid", "spsa_lr=0.05,0.2",
                        "--no-calibrate", "--out", str(out))
    assert code == 0 and "runs: 3 finished (skipped)" in printed, printed


def test_the_report_groups_a_real_sweep_by_variant(variant_sweep, monkeypatch, tmp_path):
    out, _ = variant_sweep
    runs = collect_runs(out)
    assert sorted((r.variant, r.algo) for r in runs) == [
        ("ctop-spsa_lr=0.05", "ctop"), ("ctop-spsa_lr=0.2", "ctop"), ("td3", "td3")]
    table = build_table(runs)
    assert table.algos == ["ctop-spsa_lr=0.05", "ctop-spsa_lr=0.2", "td3"]
    assert [table.label(a) for a in table.algos] == ["cTOP spsa_lr=0.05", "cTOP spsa_lr=0.2",
                                                     "TD3"]
    header = render_markdown(table).splitlines()[2]
    assert header.startswith("| Task | cTOP spsa_lr=0.05 | cTOP spsa_lr=0.2 | TD3 |")
    legends = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: legends.append(
        [t.get_text() for t in fig.axes[0].get_legend().get_texts()]) or path)
    paths = figures.write_figures(table, tmp_path)
    assert legends[0] == ["cTOP spsa_lr=0.05 (n=1)", "cTOP spsa_lr=0.2 (n=1)", "TD3 (n=1)"]
    assert [p.name for p in paths] == ["curves_Pendulum-v1.png",
                                       "beta_ctop-spsa_lr=0.05_Pendulum-v1.png",
                                       "beta_ctop-spsa_lr=0.2_Pendulum-v1.png"]


def _variant_run(root: Path, algo: str, seed: int, final: float, values: dict,
                 state: str = "finished") -> None:
    folder = make_run(root, "Hopper-v5", algo, seed, [0.0, final], state=state)
    data = json.loads((folder / "config.json").read_text())
    name = name_of(algo, values)
    data["variant"] = {"name": name, "algo": algo, "values": values}
    data["config"].update(values)
    (folder / "config.json").write_text(json.dumps(data))


def test_report_aggregates_per_variant_and_keeps_the_paper_for_plain_algorithms(tmp_path):
    for seed in range(3):
        make_run(tmp_path / "plain", "Hopper-v5", "ctop", seed, [0.0, 3367.0 + seed])
        _variant_run(tmp_path / "a", "ctop", seed, 2 * 3367.0, {"spsa_lr": 0.05})
        _variant_run(tmp_path / "b", "ctop", seed, 3 * 3367.0, {"spsa_lr": 0.2})
    # the same variant and seed again, unfinished: the finished one counts, once
    _variant_run(tmp_path / "b2", "ctop", 2, 0.0, {"spsa_lr": 0.2}, state="interrupted")
    runs = collect_runs(tmp_path)
    assert len(runs) == 9
    table = build_table(runs)
    assert table.algos == ["ctop", "ctop-spsa_lr=0.05", "ctop-spsa_lr=0.2"]
    assert table.paper_algos == ["ctop"]
    assert table.cell("Hopper-v5", "ctop-spsa_lr=0.2").mean == 3 * 3367.0
    header = render_markdown(table).splitlines()[2]
    assert header == ("| Task | cTOP | cTOP spsa_lr=0.05 | cTOP spsa_lr=0.2 | "
                      "cTOP (paper) |")
    agg = compute_aggregate(table, reps=200)
    assert agg.iqm["ctop-spsa_lr=0.05"].value == pytest.approx(2.0)
    assert agg.iqm["ctop-spsa_lr=0.2"].value == pytest.approx(3.0)
    assert agg.poi[("ctop", "ctop-spsa_lr=0.2")].value == 0.0
    md = render_aggregate_md(agg)
    assert "| cTOP spsa_lr=0.2 | 3.000 |" in md and "P(cTOP > cTOP spsa_lr=0.05)" in md


def test_train_grid_trains_each_variant_and_resume_checks_them(tmp_path, capsys):
    out = tmp_path / "t"
    code, printed = cli("train", "--env", "Pendulum-v1", "--algo", "top-td3,ctop", "--grid",
                        "spsa_c=0.5,2", *TRAIN_OPTIONS, "--out", str(out))
    assert code == 0, printed + capsys.readouterr().err
    names = sorted(p.name for p in (out / "Pendulum-v1").iterdir())
    assert names == ["ctop-spsa_c=0.5", "ctop-spsa_c=2.0", "top-td3"]
    expect_user_error(capsys, ["train", "--resume", str(out), "--grid", "spsa_c=0.5,3"],
                      "--grid names the variants ctop-spsa_c=0.5, ctop-spsa_c=3.0, top-td3, "
                      "not the run's")


# --------------------------------------------------------------------------- review fixes


def test_a_grid_value_none_of_a_beta_bound_is_no_bound_as_on_the_command_line():
    """spall's default bounds are [-1, 1]: ``none`` lifts one, as --beta-max none does,
    and ``none`` beside -1 are two points, not one."""
    upper = grid("--algos", "ctop", "--spsa-schedule", "spall", "--grid", "beta_max=none,0.5")
    assert upper.variants == ["ctop-beta_max=none", "ctop-beta_max=0.5"]
    assert [(c.beta_min, c.beta_max) for c in upper.configs] == [(-1.0, "none"), (-1.0, 0.5)]
    line = TrainConfig(env="Pendulum-v1", spsa_schedule="spall", beta_max="none").resolved()
    assert upper.configs[0].beta_max == line.beta_max == "none"
    lower = grid("--algos", "ctop", "--spsa-schedule", "spall", "--grid", "beta_min=none,-1")
    assert [(c.beta_min, c.beta_max) for c in lower.configs] == [("none", 1.0), (-1.0, 1.0)]
    assert len(set(lower.variants)) == 2


def test_an_option_a_grid_point_does_not_read_is_dropped_before_the_point_is_checked():
    """ewma reads no spsa_perturbation (it draws the clipped normal), so ewma x bernoulli
    is ewma: three points, not a refused grid; a point contradictory by itself still is."""
    g = grid("--algos", "ctop", "--grid", "spsa_schedule=ewma,spall",
             "--grid", "spsa_perturbation=normal,bernoulli")
    assert g.variants == ["ctop-spsa_schedule=ewma",
                          "ctop-spsa_schedule=spall-spsa_perturbation=normal",
                          "ctop-spsa_schedule=spall-spsa_perturbation=bernoulli"]
    assert [(c.spsa_schedule, c.spsa_perturbation) for c in g.configs] == [
        ("ewma", "normal"), ("spall", "normal"), ("spall", "bernoulli")]
    with pytest.raises(ConfigError, match="^--beta-min 1.0 must not exceed --beta-max -1.0$"):
        grid("--algos", "ctop", "--grid", "beta_min=1", "--grid", "beta_max=-1,2")
    with pytest.raises(ConfigError, match="--spsa-perturbation bernoulli needs "
                                          "--spsa-schedule spall"):
        grid("--algos", "ctop", "--spsa-perturbation", "bernoulli", "--grid", "spsa_lr=0.1,0.2")
