"""The report's reference curves (ctoprl.report.reference): the packaged TOP curves against
the published files, the windowed reference at a cell's step and its verdict, a results
folder as the reference, --reference none, the figures' bands, the command line's errors,
and ``ctoprl report`` on a tiny real run."""

from __future__ import annotations

import contextlib
import csv
import io
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ctoprl import report
from ctoprl.cli import main
from ctoprl.report import reference as ref_mod
from ctoprl.report.reference_render import REFERENCE_COLUMNS, reference_bands
from tests.helpers import ROOT, expect_user_error, make_grid, make_run, snapshot

SHARED = ROOT.parent / "shared" / "reference" / "top-curves"  # CI copies shared/ beside
TASKS = ["Ant-v2", "HalfCheetah-v2", "Hopper-v2", "Humanoid-v2", "InvertedDoublePendulum-v2",
         "Reacher-v2", "Walker2d-v2"]


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def hopper() -> np.ndarray:
    """The packaged Hopper-v2 curves, float64, (10 seeds, 1000 columns: step 1000 * i)."""
    return ref_mod.top_arrays()["Hopper-v2"].astype(np.float64)


def window_ref(columns: slice) -> tuple[float, float]:
    """Across-seed mean and std (ddof=0) of each seed's mean over ``columns``."""
    per_seed = hopper()[:, columns].mean(axis=1)
    return float(per_seed.mean()), float(per_seed.std())


# ----------------------------------------------------------------------------- the data


@pytest.mark.skipif(not SHARED.is_dir(), reason=f"no published curves at {SHARED} "
                    "(shared/ is copied beside the clone in CI)")
def test_packaged_curves_reproduce_the_published_files(tmp_path):
    arrays = ref_mod.top_arrays()
    files = sorted(SHARED.glob("*-v2.csv"))
    assert [f.stem for f in files] == TASKS == sorted(arrays)
    for f in files:
        text = [line.rstrip(",").split(",") for line in f.read_text().splitlines() if line]
        values = np.array(text, dtype=np.float64)
        assert values.shape == (10, 1000) == arrays[f.stem].shape
        assert np.array_equal(arrays[f.stem], values.astype(np.float32)), f.stem
        np.testing.assert_allclose(arrays[f.stem], values, rtol=1e-7, atol=0)
    # the tool regenerates the same arrays from the files
    out = tmp_path / "again.npz"
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "top_curves.py"), str(SHARED),
                           str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    with np.load(out, allow_pickle=False) as again:
        assert sorted(again.files) == TASKS
        for task in TASKS:
            assert np.array_equal(again[task], arrays[task]), task


def test_packaged_metadata_records_source_tasks_and_protocol():
    meta = ref_mod.top_metadata()
    assert "tedmoskovitz/TOP" in meta["source"]
    assert "8274737b1d47fd608ef9668966191e4b280f8931" in meta["source"]
    assert meta["tasks"] == TASKS and meta["algo"] == "top-td3"
    assert meta["eval_every"] == 1000 and meta["total_steps"] == 1_000_000
    assert "one episode" in meta["evaluation"] and "-v2" in meta["simulator"]
    assert "10 episodes" in meta["ours"] and "25,000" in meta["training"]
    assert all(a.shape == (10, 1000) and a.dtype == np.float32
               for a in ref_mod.top_arrays().values())


def test_a_wheel_ships_the_curves():
    """pyproject's package-data names the packaged files, so a non-editable install has them."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    patterns = setup["package-data"]["ctoprl.report"]
    data = ROOT / "ctoprl" / "report"
    for name in ("data/top_curves.npz", "data/top_curves.json"):
        assert (data / name).is_file() and any((data / name).match(str(data / p))
                                               for p in patterns), name


# ----------------------------------------------------------------------------- windows


def test_top_reference_is_each_seeds_mean_of_its_last_10_evaluations():
    curve = ref_mod.top_reference().curve_for("Hopper-v5", "ctop-spsa_lr=0.05", "ctop")
    assert curve.task == "Hopper-v2" and curve.window == 10 and len(curve.seeds) == 10
    # 20k: columns 11..20 (steps 11k..20k); 25.5k: the same plus 21..25, i.e. 16..25
    for step, cols in ((20_000, slice(11, 21)), (25_500, slice(16, 26)),
                       (5_000, slice(1, 6)),  # fewer than 10 so far; step 0 is not used
                       (1_000_000, slice(990, 1000))):  # 1M: the last column is 999k
        mean, std, n = curve.at(step)
        assert n == 10
        assert (mean, std) == pytest.approx(window_ref(cols), rel=1e-12), step
    assert curve.at(999)[2] == 0  # no evaluation by then
    assert curve.at(1_000_001)[2] == 0  # past the 1M-step runs
    assert ref_mod.top_reference().curve_for("Hopper-v5", "sac", "sac") is None
    assert ref_mod.top_reference().curve_for("dm_control/hopper-hop-v0", "td3", "td3") is None
    assert ref_mod.top_reference().curve_for("Pendulum-v1", "td3", "td3") is None


def test_verdict_is_one_reference_std_either_side():
    assert ref_mod.verdict(11.0, 10.0, 1.0) == "within"  # on the edge: within
    assert ref_mod.verdict(9.0, 10.0, 1.0) == "within"
    assert ref_mod.verdict(11.01, 10.0, 1.0) == "above"
    assert ref_mod.verdict(8.99, 10.0, 1.0) == "below"
    assert ref_mod.verdict(10.0, 10.0, 0.0) == "within"


def test_report_compares_each_cell_with_the_top_curves_at_its_own_step(tmp_path):
    mean, std = window_ref(slice(1, 4))  # cells end at 3k: columns 1..3
    finals = {"ctop": mean + 2 * std, "top-td3": mean + 0.5 * std, "td3": mean - 1.5 * std}
    for algo, final in finals.items():
        for seed in range(2):
            make_run(tmp_path, "Hopper-v5", algo, seed, [0.0, 1.0, final])
    make_grid(tmp_path, envs=("Pendulum-v1",), seeds=2)
    result = report.write_report([tmp_path], plots=False, bootstrap_reps=50)
    rows = {(r["task"], r["algo"]): r for r in read_rows(tmp_path / "table.csv")}
    expected = {"ctop": "above", "top-td3": "within", "td3": "below"}
    for algo, verdict in expected.items():
        row = rows[("Hopper-v5", algo)]
        assert row["verdict"] == verdict and row["ref_task"] == "Hopper-v2"
        assert float(row["ref_mean"]) == pytest.approx(mean, rel=1e-12)
        assert float(row["ref_std"]) == pytest.approx(std, rel=1e-12)
        assert (row["ref_seeds"], row["ref_steps"], row["ref_window"]) == ("10", "3000", "10")
        assert float(row["mean"]) == pytest.approx(finals[algo])
    assert all(rows[("Pendulum-v1", a)]["verdict"] == "" for a in expected)
    d = 0 if abs(mean) >= 100 else 1
    text = f"{mean:.{d}f} ± {std:.{d}f} (10, 3k): above"
    assert f"| Hopper-v5 | TOP-TD3, Hopper-v2 | {text} |" in result.table_md
    assert "last 10 evaluations at or before the cell's step" in result.table_md
    assert "gym -v2" in result.table_md and "8274737b" in result.table_md
    assert "Paper: Table 1" in result.table_md  # the 1M-step Table 1 stays
    tex = (tmp_path / "table.tex").read_text()
    assert "TOP-TD3, Hopper-v2" in tex and ": within" in tex and r"\pm" in tex


def test_reference_none_leaves_the_report_as_it_was(tmp_path):
    make_grid(tmp_path / "a", envs=("Hopper-v5",), seeds=2)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    on = report.write_report([tmp_path / "a"], plots=False, bootstrap_reps=50)
    off = report.write_report([tmp_path / "b"], plots=False, bootstrap_reps=50, curves="none")
    assert off.reference is None and "Reference at" not in off.table_md
    assert on.table_md.startswith(off.table_md) and "Reference at" in on.table_md
    rows_on, rows_off = (read_rows(tmp_path / x / "table.csv") for x in ("a", "b"))
    assert not set(REFERENCE_COLUMNS) & set(rows_off[0])
    assert [{k: r[k] for k in rows_off[0]} for r in rows_on] == rows_off  # own numbers kept
    for name in ("aggregate.csv", "aggregate.md"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()


# ----------------------------------------------------------------------------- a folder


def _old_and_new(tmp_path: Path) -> tuple[Path, Path]:
    old, new = tmp_path / "old", tmp_path / "new"
    make_run(old, "Hopper-v5", "td3", 0, [10.0, 20.0, 30.0])
    make_run(old, "Hopper-v5", "td3", 1, [10.0, 40.0, 50.0])
    make_run(old, "Hopper-v5", "td3", 2, [10.0, 60.0])  # reaches 2k only
    make_run(old, "Hopper-v5", "ctop", 0, [100.0, 200.0, 300.0])
    make_run(old, "Hopper-v5", "ctop", 1, [100.0, 300.0, 500.0])
    for seed, final in enumerate((34.0, 46.0)):
        make_run(new, "Hopper-v5", "td3", seed, [0.0, 0.0, final])
    make_run(new, "Hopper-v5", "ctop", 0, [0.0, 400.0], total_steps=3000, state="running")
    return old, new


def test_a_results_folder_is_the_reference_of_the_same_variant(tmp_path):
    old, new = _old_and_new(tmp_path)
    result = report.write_report([new], plots=False, bootstrap_reps=50, curves=old, last_k=2)
    rows = {r["algo"]: r for r in read_rows(new / "table.csv")}
    # td3 at 3k, last 2 evaluations: old seeds 0, 1 -> 25, 45 (seed 2 stops at 2k): 35 ± 10;
    # new: (0 + 34) / 2, (0 + 46) / 2 -> 20, below 25
    td3 = rows["td3"]
    assert (float(td3["ref_mean"]), float(td3["ref_std"])) == (35.0, 10.0)
    assert (td3["ref_seeds"], td3["ref_steps"], td3["ref_window"]) == ("2", "3000", "2")
    assert float(td3["mean"]) == 20.0 and td3["verdict"] == "below"
    # ctop's one seed at 2k: old ctop seeds at 2k -> (100+200)/2, (100+300)/2 = 150, 200;
    # 175 ± 25; new (0 + 400) / 2 = 200: within
    ctop = rows["ctop"]
    assert (float(ctop["ref_mean"]), float(ctop["ref_std"])) == (175.0, 25.0)
    assert ctop["ref_steps"] == "2000" and ctop["verdict"] == "within"
    assert ctop["ref_variant"] == "ctop" and ctop["ref_task"] == "Hopper-v5"
    assert f"the runs of {old} (each cell's own variant" in result.table_md
    assert "last 2 evaluations" in result.table_md


def test_a_results_folder_variant_chosen_by_name(tmp_path):
    old, new = _old_and_new(tmp_path)
    report.write_report([new], plots=False, bootstrap_reps=50, curves=old,
                        curves_variant="td3")
    rows = {r["algo"]: r for r in read_rows(new / "table.csv")}
    # last_k 1: td3 at 3k: 30, 50 -> 40 ± 10, new 40 ± 6: within; ctop (400) vs td3 at 2k:
    # 20, 40, 60 -> 40 ± 16.3: above
    assert (float(rows["td3"]["ref_mean"]), float(rows["td3"]["ref_std"])) == (40.0, 10.0)
    assert rows["td3"]["verdict"] == "within"
    assert rows["ctop"]["ref_variant"] == "td3" and rows["ctop"]["ref_seeds"] == "3"
    assert float(rows["ctop"]["ref_std"]) == pytest.approx(np.std([20.0, 40.0, 60.0]))
    assert rows["ctop"]["verdict"] == "above"


def test_bands_follow_the_reference_and_are_drawn_under_the_runs(tmp_path):
    from matplotlib.figure import Figure  # the figures' own drawing, as write_figures does

    from ctoprl.report import figures

    make_grid(tmp_path, envs=("Hopper-v5",), seeds=2)
    table = report.build_table(report.collect_runs(tmp_path))
    cmp = ref_mod.compare(table, ref_mod.top_reference())
    (band,) = reference_bands(table, cmp)["Hopper-v5"]
    assert band.steps.tolist() == [1000, 2000, 3000] and band.variant is None
    for i, step in enumerate(band.steps):
        mean, std = window_ref(slice(1, step // 1000 + 1))
        assert (band.mean[i], band.std[i]) == pytest.approx((mean, std), rel=1e-12)
    assert "TOP reference" in band.label and "Hopper-v2" in band.label
    ax = Figure().subplots()
    figures._reference_bands(ax, [band], table.algos)
    assert ax.lines[0].get_label() == band.label and len(ax.collections) == 1
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), band.mean)
    result = report.write_report([tmp_path], bootstrap_reps=50)
    assert (tmp_path / "curves_Hopper-v5.png") in result.paths
    with_band = (tmp_path / "curves_Hopper-v5.png").read_bytes()
    report.write_report([tmp_path], bootstrap_reps=50, curves="none")
    assert (tmp_path / "curves_Hopper-v5.png").read_bytes() != with_band


# ----------------------------------------------------------------------------- command line


@pytest.mark.parametrize("argv, message", [
    (["--reference", "{missing}"], "not a results folder"),
    (["--reference", "{empty}"], "no run folders"),
    (["--reference", "{old}", "--reference-variant", "sac"],
     "--reference-variant 'sac': not a variant of"),
    (["--reference-variant", "td3"], "--reference-variant needs --reference FOLDER"),
    (["--reference", "none", "--reference-variant", "td3"], "needs --reference FOLDER"),
    (["--reference", "none", "--reference", "{old}"], "one reference curve set"),
])
def test_bad_references_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, argv, message):
    old, new = _old_and_new(tmp_path)
    (tmp_path / "empty").mkdir()
    paths = {"missing": tmp_path / "missing", "empty": tmp_path / "empty", "old": old}
    before = snapshot(new)
    argv = [a.format(**paths) for a in argv]
    expect_user_error(capsys, ["report", str(new), *argv], message)
    assert snapshot(new) == before


def test_reference_and_normalisers_together(tmp_path, capsys):
    make_grid(tmp_path, envs=("Hopper-v5",), seeds=3)
    assert main(["report", str(tmp_path), "--no-plots", "--bootstrap-reps", "50",
                 "--reference", "Hopper=1000", "--reference", "none"]) == 0
    out = capsys.readouterr().out
    assert "| Hopper-v5 | 1000 | given |" in out and "Reference at" not in out


# ----------------------------------------------------------------------------- real runs

REAL = ["train", "--env", "Hopper-v5", "--algo", "top-td3,td3", "--seed", "0",
        "--total-steps", "1000", "--random-steps", "900", "--learning-starts", "900",
        "--batch-size", "8", "--actor-hidden", "8", "--critic-hidden", "8",
        "--n-quantiles", "3", "--eval-every", "500", "--eval-episodes", "1",
        "--checkpoint-every", "1000", "--no-compile", "--threads", "1", "--no-progress"]


@pytest.fixture(scope="module")
def real_runs(tmp_path_factory) -> Path:
    """TOP-TD3 and TD3 on Hopper-v5, 1,000 env steps (100 updates of 8-unit networks),
    evaluations at 500 and 1,000: trained by ``ctoprl train`` (``main``, in this process)."""
    out = tmp_path_factory.mktemp("real") / "sweep"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main([*REAL, "--out", str(out)])
    assert code == 0, printed.getvalue()
    return out


def report_main(capsys, *argv: str) -> str:
    """``ctoprl report ARGV`` in this process: exit 0; what it printed."""
    capsys.readouterr()
    code = main(["report", *argv])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    return printed.out


def test_report_of_real_runs_prints_the_reference_and_draws_its_band(real_runs, tmp_path,
                                                                     capsys):
    root = shutil.copytree(real_runs, tmp_path / "runs")
    printed = report_main(capsys, str(root), "--bootstrap-reps", "50")
    mean, std = window_ref(slice(1, 2))  # at 1k: the one evaluation at 1k
    d = 0 if abs(mean) >= 100 else 1
    line = next(x for x in printed.splitlines() if x.startswith("| Hopper-v5 | TOP-TD3"))
    assert line.count(f"{mean:.{d}f} ± {std:.{d}f} (10, 1k): ") == 2, line
    rows = {r["algo"]: r for r in read_rows(root / "table.csv")}
    for algo in ("top-td3", "td3"):
        evals = read_rows(root / "Hopper-v5" / algo / "seed_0" / "evals.csv")
        own = float(evals[-1]["return_mean"])
        assert float(rows[algo]["mean"]) == own  # the run's own number
        assert rows[algo]["verdict"] == ref_mod.verdict(own, mean, std)
        assert float(rows[algo]["ref_mean"]) == pytest.approx(mean, rel=1e-12)
    assert (root / "curves_Hopper-v5.png").stat().st_size > 1000

    off = report_main(capsys, str(root), "--reference", "none", "--no-plots",
                      "--bootstrap-reps", "50")
    assert "Reference at" not in off
    assert "verdict" not in (root / "table.csv").read_text().splitlines()[0]

    again = report_main(capsys, str(root), "--reference", str(real_runs),
                        "--reference-variant", "td3", "--no-plots", "--bootstrap-reps", "50")
    rows = {r["algo"]: r for r in read_rows(root / "table.csv")}
    assert rows["td3"]["verdict"] == "within" and rows["td3"]["ref_std"] == "0.0"
    assert rows["td3"]["ref_mean"] == rows["td3"]["mean"]
    assert "| Hopper-v5 | td3, Hopper-v5 | " in again
