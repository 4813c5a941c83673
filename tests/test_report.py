"""ctoprl.report on synthetic results folders with known values."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from ctoprl import report
from tests.helpers import PAPER_ENVS, REPORT_ALGOS, make_grid, make_run


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_collect_runs_finds_nested_runs_and_skips_others(tmp_path):
    make_grid(tmp_path, envs=("Hopper-v5",), seeds=2)
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "config.json").write_text("{}")  # no evals/status: not a run
    runs = report.collect_runs(tmp_path)
    assert len(runs) == 6
    run = next(r for r in runs if r.algo == "top-td3" and r.seed == 1)
    assert run.env == "Hopper-v5" and run.finished and run.total_steps == 3000
    assert run.eval_steps.tolist() == [1000, 2000, 3000]
    assert run.score() == pytest.approx(910.0)


def test_duplicate_seed_counts_once(tmp_path):
    make_run(tmp_path / "a", "Hopper-v5", "td3", 0, [1.0, 2.0])
    make_run(tmp_path / "b", "Hopper-v5", "td3", 0, [1.0, 2.0, 3.0])
    runs = report.collect_runs(tmp_path)
    assert len(runs) == 1 and runs[0].score() == 3.0
    result = report.write_report([tmp_path], plots=False)
    assert "duplicate Hopper-v5/td3/seed 0" in result.table_md


def test_table_means_std_and_csv(tmp_path):
    finals = make_grid(tmp_path)
    result = report.write_report([tmp_path], plots=False, bootstrap_reps=200)
    rows = read_rows(tmp_path / "table.csv")
    with (tmp_path / "table.csv").open() as f:
        header = next(csv.reader(f))
    assert header[:7] == ["task", "algo", "mean", "std", "seeds", "steps", "bold"]
    assert len(rows) == 9
    assert [r["algo"] for r in rows[:3]] == ["ctop", "top-td3", "td3"]
    assert [r["task"] for r in rows[::3]] == list(PAPER_ENVS)
    for row in rows:
        scores = [finals[(row["task"], row["algo"], s)] for s in range(3)]
        assert float(row["mean"]) == pytest.approx(np.mean(scores))
        assert float(row["std"]) == pytest.approx(np.std(scores, ddof=0))
        assert row["seeds"] == "3" and row["steps"] == "3000" and row["complete"] == "true"
    # Hopper: ctop 1010 ± 8.2 is best; top-td3 910 ± 8.2 and td3 are far below.
    hopper = {r["algo"]: r["bold"] for r in rows if r["task"] == "Hopper-v5"}
    assert hopper == {"ctop": "true", "top-td3": "false", "td3": "false"}
    assert "**1010 ± 8** (3, 3k)" in result.table_md
    assert "910 ± 8 (3, 3k)" in result.table_md
    assert result.table_md.splitlines()[2].startswith("| Task | cTOP | TOP-TD3 | TD3 |")
    tex = (tmp_path / "table.tex").read_text()
    assert r"\textbf{1010 $\pm$ 8}" in tex and r"\begin{tabular}" in tex


def test_bold_rule_uses_population_std(tmp_path):
    # best 100 ± 0; top-td3 [87, 95, 103]: std 6.53 -> 101.5 >= 100, bold;
    # td3 [89, 95, 101]: std 4.90 -> 99.9 < 100, not bold (ddof=1 would give 6 and bold it).
    for algo, finals in {"ctop": [100, 100, 100], "top-td3": [87, 95, 103],
                         "td3": [89, 95, 101]}.items():
        for seed, final in enumerate(finals):
            make_run(tmp_path, "Pendulum-v1", algo, seed, [0.0, float(final)])
    table = report.build_table(report.collect_runs(tmp_path))
    bold = {c.algo: c.bold for c in table.row("Pendulum-v1")}
    assert bold == {"ctop": True, "top-td3": True, "td3": False}
    assert table.cell("Pendulum-v1", "td3").std == pytest.approx(np.sqrt(24))


def test_paper_columns_only_for_paper_tasks(tmp_path):
    make_grid(tmp_path / "paper", seeds=1)
    md = report.write_report([tmp_path / "paper"], plots=False).table_md
    assert "cTOP (paper)" in md and "TD3 (paper)" in md
    assert "3630 ± 120" in md and "12321 ± 657" in md
    rows = read_rows(tmp_path / "paper" / "table.csv")
    assert rows[0]["paper_mean"] == "3630" and rows[0]["paper_std"] == "120"

    make_grid(tmp_path / "other", envs=("Pendulum-v1", "InvertedPendulum-v5"), seeds=1)
    md = report.write_report([tmp_path / "other"], plots=False).table_md
    assert "paper" not in md.lower()
    assert "paper" not in (tmp_path / "other" / "table.tex").read_text().lower()
    assert all(r["paper_mean"] == "" for r in read_rows(tmp_path / "other" / "table.csv"))


def test_partial_results_are_marked(tmp_path):
    env = "Hopper-v5"
    for seed in range(3):
        make_run(tmp_path, env, "ctop", seed, [1.0, 2.0, 3.0])
        make_run(tmp_path, env, "td3", seed, [1.0, 2.0, 3.0])
    # top-td3: one seed still running at step 2000 of 3000, and only 2 seeds
    make_run(tmp_path, env, "top-td3", 0, [1.0, 2.0, 3.0])
    make_run(tmp_path, env, "top-td3", 1, [1.0, 5.0], total_steps=3000, state="running")
    result = report.write_report([tmp_path], plots=False)
    rows = {r["algo"]: r for r in read_rows(tmp_path / "table.csv")}
    assert rows["ctop"]["complete"] == "true" and rows["td3"]["complete"] == "true"
    top = rows["top-td3"]
    assert top["complete"] == "false" and top["seeds"] == "2" and top["steps"] == "2000"
    assert float(top["mean"]) == pytest.approx(4.0)  # latest evaluations 3 and 5
    assert "not finished (running)" in top["note"] and "where other cells have 3" in top["note"]
    assert "†" in result.table_md
    footnote = next(line for line in result.table_md.splitlines() if line.startswith("† "))
    assert "Hopper-v5, TOP-TD3" in footnote and "2k of 3k steps" in footnote
    assert r"$^\dagger$" in (tmp_path / "table.tex").read_text()


def test_last_k_averages_last_evaluations(tmp_path):
    make_run(tmp_path, "Pendulum-v1", "td3", 0, [10.0, 20.0, 30.0])
    make_run(tmp_path, "Pendulum-v1", "td3", 1, [10.0, 40.0, 50.0])
    result = report.write_report([tmp_path], last_k=2, plots=False)
    row = read_rows(tmp_path / "table.csv")[0]
    assert float(row["mean"]) == pytest.approx((25.0 + 45.0) / 2)
    assert float(row["std"]) == pytest.approx(10.0)
    assert row["last_k"] == "2"
    assert "last 2 evaluations" in result.table_md
    with pytest.raises(report.ReportError):
        report.write_report([tmp_path], last_k=0)


def test_figures_are_written(tmp_path):
    make_grid(tmp_path, envs=("Hopper-v5", "Pendulum-v1"), seeds=2, episodes=True)
    result = report.write_report([tmp_path], bootstrap_reps=100)
    for env in ("Hopper-v5", "Pendulum-v1"):
        for name in (f"curves_{env}.png", f"beta_ctop_{env}.png", f"arms_top-td3_{env}.png"):
            path = tmp_path / name
            assert path in result.paths
            assert path.stat().st_size > 1000
            assert path.read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "aggregate.png").stat().st_size > 1000


def test_aggregate_outputs(tmp_path):
    make_grid(tmp_path, seeds=3)
    result = report.write_report([tmp_path], plots=False, bootstrap_reps=300)
    rows = read_rows(tmp_path / "aggregate.csv")
    iqm = {r["algo"]: r for r in rows if r["metric"] == "iqm"}
    assert set(iqm) == set(REPORT_ALGOS)
    # Hopper's ctop scores 1000, 1010, 1020 over paper TD3 3367 (same pattern for others)
    agg = result.aggregate
    assert agg.references["Hopper-v5"] == (3367.0, "paper TD3")
    expected = np.sort(np.concatenate([
        (1000.0 * (t + 1) + 10.0 * np.arange(3)) / ref
        for t, ref in enumerate((3367.0, 4529.0, 12321.0))]))[2:-2].mean()
    assert float(iqm["ctop"]["estimate"]) == pytest.approx(expected)
    for r in rows:
        assert float(r["ci_low"]) <= float(r["estimate"]) <= float(r["ci_high"])
    poi = {r["other"]: float(r["estimate"]) for r in rows if r["metric"] != "iqm"}
    assert poi == {"top-td3": 1.0, "td3": 1.0}  # cTOP beats both on every task and seed
    assert "P(cTOP > TOP-TD3)" in result.aggregate_md


def test_aggregate_reference_fallbacks_and_override(tmp_path):
    make_grid(tmp_path, envs=("Pendulum-v1",), seeds=1)
    table = report.build_table(report.collect_runs(tmp_path))
    assert report.task_reference(table, "Pendulum-v1") == (800.0, "TD3 mean here")
    assert report.task_reference(table, "Pendulum-v1", {"Pendulum": 5.0}) == (5.0, "given")
    # a DMC task's scores are divided by its maximum return, 1,000, before any TD3 mean
    assert report.task_reference(table, "dm_control/walker-walk-v0") == (1000.0, "DMC maximum")
    assert report.task_reference(table, "dm_control/walker-walk-v0", {"walker-walk": 9.0}) == (
        9.0, "given")
    # too few runs (1 per algorithm): skipped with a note, files still written
    result = report.write_report([tmp_path], plots=False)
    assert "skipped" in result.aggregate_md and "fewer than 3" in result.aggregate_md
    assert read_rows(tmp_path / "aggregate.csv") == []


def test_compare_two_roots(tmp_path):
    make_grid(tmp_path / "a", envs=("Hopper-v5",), seeds=2)
    make_grid(tmp_path / "b", envs=("Hopper-v5",), seeds=2)
    # shift root b's td3 seed 0 by +40: mean +20
    b_td3 = tmp_path / "b" / "Hopper-v5" / "td3" / "seed_0" / "evals.csv"
    b_td3.write_text(b_td3.read_text().replace("800.0", "840.0"))
    result = report.write_report([tmp_path / "a", tmp_path / "b"], plots=False)
    assert tmp_path / "a" / "compare.md" in result.paths
    assert not (tmp_path / "b" / "table.md").exists()
    rows = {r["algo"]: r for r in read_rows(tmp_path / "a" / "compare.csv")}
    assert float(rows["td3"]["mean_1"]) == pytest.approx(805.0)
    assert float(rows["td3"]["mean_2"]) == pytest.approx(825.0)
    assert float(rows["td3"]["diff_2"]) == pytest.approx(20.0)
    assert float(rows["ctop"]["diff_2"]) == pytest.approx(0.0)
    assert "| Hopper-v5 | TD3 | 805 ± 5 (2, 3k) | 825 ± 15 (2, 3k) | +20 |" in result.compare_md
    assert result.compare_md in result.text


def test_missing_or_empty_root_raises(tmp_path):
    with pytest.raises(report.ReportError):
        report.write_report([tmp_path / "nope"])
    with pytest.raises(report.ReportError):
        report.write_report([tmp_path])
