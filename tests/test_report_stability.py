"""The report's beta stability: the across-seed spread of beta_bar per variant and Spall's
no-signal band, recomputed by hand from hand-made episodes.csv files."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from ctoprl.report import write_report
from tests.helpers import make_run

# Two seeds of a spall variant: (env_step, beta_bar, spsa_a, grad); a's updates on every row.
SPALL = {0: [(100, 0.1, 0.1, 1.0), (200, 0.1, 0.05, -2.0), (300, 0.0, 0.04, 1.0)],
         1: [(100, -0.1, 0.1, 1.0), (200, -0.1, 0.05, 2.0), (300, 0.4, 0.04, -3.0)]}


def spall_run(root: Path, seed: int) -> Path:
    run = make_run(root, "Hopper-v5", "ctop", seed, [100.0, 200.0], every=150)
    with (run / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "env_step", "return", "length", "beta", "beta_bar", "spsa_a",
                    "grad", "q_bias"])
        for i, (step, bar, a, g) in enumerate(SPALL[seed]):
            w.writerow([i + 1, step, 1.0, 100, bar, bar, a, g, ""])
    return run


def test_spread_and_no_signal_band_by_hand(tmp_path):
    root = tmp_path / "runs"
    for seed in (0, 1):
        spall_run(root, seed)
    make_run(root, "Hopper-v5", "td3", 0, [50.0, 60.0], every=150)  # no beta_bar: no row
    result = write_report(root, bootstrap_reps=50)
    with open(root / "beta_stability.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["task"], r["variant"], r["seeds"]) for r in rows] == [("Hopper-v5", "ctop", "2")]
    row = rows[0]
    # at step 300 beta_bar is 0.0 and 0.4: population std 0.2
    assert float(row["beta_bar_std_final"]) == pytest.approx(0.2)
    # the starts 0.1 and -0.1: variance 0.01; E[g^2] over both seeds' grads:
    # (1 + 4 + 1 + 1 + 4 + 9) / 6 = 20/6; sum a_k^2 of the first run = 0.01 + 0.0025 + 0.0016
    band = math.sqrt(0.01 + 20 / 6 * (0.01 + 0.0025 + 0.0016))
    assert float(row["no_signal_band_final"]) == pytest.approx(band)
    # second half, steps 150-300: the std |b0 - b1| / 2 is 0.1 over 150-200, then
    # |0.1 - 0.3 t| over 200-300 (mean 1/60 + 1/15): (0.1*50 + 0.08333*100)/150, up to the
    # 300-point grid's discretisation
    expected = (0.1 * 50 + (1 / 60 + 1 / 15) * 100) / 150
    assert float(row["beta_bar_std_second_half"]) == pytest.approx(expected, abs=1e-3)
    assert (root / "beta_spread_Hopper-v5.png").stat().st_size > 1000
    assert root / "beta_stability.csv" in result.paths


def test_one_seed_has_no_spread(tmp_path):
    root = tmp_path / "runs"
    spall_run(root, 0)
    result = write_report(root, bootstrap_reps=50)
    assert not (root / "beta_stability.csv").exists()
    assert not (root / "beta_spread_Hopper-v5.png").exists()
    assert result.paths
