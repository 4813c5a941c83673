"""``ctoprl report`` on synthetic results folders (tests/helpers.py's make_grid, make_run)."""

from __future__ import annotations

import pytest

from ctoprl.cli import main
from tests.helpers import PAPER_ENVS, make_grid, make_run


def report(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["report", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_report_prints_the_table_and_writes_files(tmp_path, capsys):
    finals = make_grid(tmp_path, seeds=3, episodes=True)
    code, out, err = report(capsys, str(tmp_path), "--bootstrap-reps", "200")
    assert code == 0, err
    # Hopper: cTOP seeds 1000, 1010, 1020 -> 1010 ± 8.2 (population std), 3 seeds, 3k steps.
    assert finals[("Hopper-v5", "ctop", 2)] == 1020.0
    assert "| Hopper-v5 | **1010 ± 8** (3, 3k)" in out
    assert "cTOP (paper)" in out and "IQM" in out
    assert (tmp_path / "table.md").read_text() in out
    for name in ("table.md", "table.tex", "table.csv", "aggregate.md", "aggregate.csv",
                 "aggregate.png", "curves_Hopper-v5.png", "beta_ctop_Hopper-v5.png",
                 "beta_stability.csv", "beta_spread_Hopper-v5.png"):
        assert (tmp_path / name).is_file(), name
    # 15 files, and cTOP's 3 seeds give beta_stability.csv and a spread figure per task (3)
    assert f"report: wrote 19 file(s) to {tmp_path}" in out


def test_report_options_last_k_no_plots_and_out(tmp_path, capsys):
    root = tmp_path / "results"
    for seed in range(3):
        make_run(root, "Hopper-v5", "td3", seed, [100.0, 200.0, 300.0 + 100 * seed])
    dest = tmp_path / "report"
    code, out, err = report(capsys, str(root), "--last-k", "2", "--no-plots",
                            "--out", str(dest), "--bootstrap-reps", "50")
    assert code == 0, err
    # Last 2 evaluations per seed: 250, 300, 350 -> 300 ± 41 (the final ones: 400 ± 82).
    assert "| Hopper-v5 | **300 ± 41** (3, 3k)" in out
    assert (dest / "table.md").is_file() and not list(dest.glob("*.png"))
    assert not (root / "table.md").exists()


def test_report_compares_two_sweeps(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    make_grid(a, envs=PAPER_ENVS[:1], seeds=3)
    for seed in range(3):
        make_run(b, "Hopper-v5", "ctop", seed, [0.0, 1100.0 + 10 * seed])
    code, out, err = report(capsys, str(a), str(b), "--no-plots", "--bootstrap-reps", "50")
    assert code == 0, err
    assert "| Hopper-v5 | cTOP | 1010 ± 8 (3, 3k) | 1110 ± 8 (3, 2k) | +100 |" in out
    assert (a / "compare.md").is_file() and (a / "compare.csv").is_file()


@pytest.mark.parametrize("argv, message", [
    (["{missing}"], "results folder not found"),
    (["{empty}"], "no run folders"),
    (["{grid}", "--last-k", "0"], "--last-k must be at least 1"),
    (["{grid}", "--bootstrap-reps", "0"], "--bootstrap-reps must be at least 1"),
    (["{grid}", "--confidence", "1.5"], "--confidence must lie in (0, 1)"),
])
def test_report_errors_are_one_line_exit_2(tmp_path, capsys, argv, message):
    grid = tmp_path / "grid"
    make_run(grid, "Hopper-v5", "td3", 0, [1.0])
    (tmp_path / "empty").mkdir()
    paths = {"missing": tmp_path / "missing", "empty": tmp_path / "empty", "grid": grid}
    code, out, err = report(capsys, *[a.format(**paths) for a in argv])
    assert code == 2
    assert err.startswith("ctoprl: error: ") and message in err
    assert err.count("\n") == 1 and out == ""
