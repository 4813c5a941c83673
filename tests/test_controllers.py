"""Optimism controllers against hand-computed numbers (SPEC sections 3 and 4).

The expected values are recomputed here with plain arithmetic (math, lists), reproducing the
controllers' documented random draws from an identically seeded Generator; the module's own
helpers are never used to produce an expected value.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ctoprl.algo.controllers import (
    ExpWeightsBandit,
    FeedbackNormaliser,
    NoController,
    OptimismController,
    SPSAController,
)
from ctoprl.config import TrainConfig
from ctoprl.training.builder import make_controller

RETURNS = [10.0, 25.0, 20.0, 40.0, 38.0, 60.0, 55.0, 57.0]


def hand_norm(window: list[float], f: float, size: int = 5) -> float:
    """Append f to the window (kept to `size`) and return (f - mean) / population std."""
    window.append(f)
    del window[:-size]
    n = len(window)
    mean = sum(window) / n
    if n < 2:
        return f - mean
    std = math.sqrt(sum((x - mean) ** 2 for x in window) / n)
    return (f - mean) / std


def feedbacks(returns: list[float]) -> list[float]:
    prev, out = 0.0, []
    for r in returns:
        out.append(r - prev)
        prev = r
    return out


# --------------------------------------------------------------------------- normaliser
def test_normaliser_one_and_two_elements() -> None:
    norm = FeedbackNormaliser(5)
    assert norm.update(7.0) == 0.0  # f = 7 - 0; one element: f - mean = 0
    # f = 10 - 7 = 3; window [7, 3]: mean 5, population std 2 -> (3 - 5) / 2
    assert norm.update(10.0) == pytest.approx(-1.0, abs=1e-15)


def test_normaliser_rolling_window() -> None:
    norm = FeedbackNormaliser(5)
    # returns 7, 10, 8, 12, 12, 17, 18 -> feedbacks 7, 3, -2, 4, 0, 5, 1
    got = [norm.update(r) for r in (7.0, 10.0, 8.0, 12.0, 12.0, 17.0, 18.0)]
    assert got[2] == pytest.approx((-2 - 8 / 3) / math.sqrt(((7 - 8 / 3) ** 2 + (3 - 8 / 3) ** 2
                                                             + (-2 - 8 / 3) ** 2) / 3))
    # 6th: window [3, -2, 4, 0, 5] (7 dropped): mean 2, squared deviations sum 34
    assert got[5] == pytest.approx(3 / math.sqrt(34 / 5), rel=1e-14)
    # 7th: window [-2, 4, 0, 5, 1]: mean 1.6, squared deviations sum 33.2
    assert got[6] == pytest.approx(-0.6 / math.sqrt(33.2 / 5), rel=1e-13)
    assert list(norm.feedbacks) == [-2.0, 4.0, 0.0, 5.0, 1.0]
    assert norm.prev_return == 18.0


def test_normaliser_zero_std_and_window_one() -> None:
    norm = FeedbackNormaliser(5)
    assert norm.update(0.0) == 0.0
    assert norm.update(0.0) == 0.0  # window [0, 0]: std 0 gives 0, not nan
    one = FeedbackNormaliser(1)
    assert [one.update(r) for r in (3.0, -4.0, 9.0)] == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError):
        FeedbackNormaliser(0)


# --------------------------------------------------------------------------- bandit
def test_bandit_first_two_episodes_literal() -> None:
    bandit = ExpWeightsBandit((-1.0, 0.0), lr=0.1, window=5, rng=np.random.default_rng(0))
    assert bandit.columns == ("beta", "arm", "p_0", "p_1")
    u = np.random.default_rng(0).random()  # 0.6369...: >= 0.5 -> arm 1
    beta = bandit.begin_episode()
    row = bandit.end_episode(10.0)
    assert (beta, row["arm"], row["beta"]) == (0.0, 1, 0.0) and u >= 0.5
    assert (row["p_0"], row["p_1"]) == (0.5, 0.5)
    assert bandit.log_weights.tolist() == [0.0, 0.0]  # f~ = 0 on a one-element window
    bandit.begin_episode()
    row = bandit.end_episode(25.0)  # f = 15, window [10, 15]: f~ = (15 - 12.5) / 2.5 = 1
    k = row["arm"]
    assert bandit.log_weights[k] == pytest.approx(0.1)  # 0.9 * 0 + 0.1 * 1 / max(e^0, 1e-4)
    assert bandit.log_weights[1 - k] == 0.0


@pytest.mark.parametrize("arms", [(-1.0, 0.0), (-1.0, 0.0, 1.0)])
def test_bandit_matches_hand_computation(arms: tuple[float, ...]) -> None:
    bandit = ExpWeightsBandit(arms, lr=0.1, window=5, rng=np.random.default_rng(7))
    ref = np.random.default_rng(7)
    w = [0.0] * len(arms)
    window: list[float] = []
    played = set()
    for ret, f in zip(RETURNS, feedbacks(RETURNS), strict=True):
        total = sum(math.exp(x) for x in w)
        p = [math.exp(x) / total for x in w]
        u = ref.random()
        arm, acc = len(arms) - 1, 0.0
        for k, pk in enumerate(p):
            acc += pk
            if u < acc:
                arm = k
                break
        fn = hand_norm(window, f)
        w[arm] = 0.9 * w[arm]
        w[arm] = w[arm] + 0.1 * fn / max(math.exp(w[arm]), 1e-4)

        assert bandit.begin_episode() == arms[arm]
        assert bandit.current_beta == arms[arm]
        row = bandit.end_episode(ret)
        assert row["arm"] == arm and row["beta"] == arms[arm]
        assert [row[f"p_{k}"] for k in range(len(arms))] == pytest.approx(p, rel=1e-12)
        assert bandit.log_weights.tolist() == pytest.approx(w, rel=1e-12, abs=1e-15)
        played.add(arm)
    assert len(played) > 1  # the sequence exercises more than one arm
    assert bandit.rng.random() == ref.random()  # exactly one draw per episode


@pytest.mark.filterwarnings("error")
def test_bandit_huge_weights_do_not_overflow() -> None:
    bandit = ExpWeightsBandit((-1.0, 0.0), rng=np.random.default_rng(0))
    bandit.log_weights[:] = [2000.0, -50.0]  # exp(2000) overflows a float64
    assert bandit.probabilities().tolist() == [1.0, 0.0]
    assert bandit.begin_episode() == -1.0
    bandit.end_episode(1.0)  # f~ = 0: only the decay, 0.9 * 2000
    assert bandit.log_weights.tolist() == [1800.0, -50.0]
    bandit.begin_episode()
    bandit.end_episode(3.0)  # f~ = 1, but 1 / exp(1620) = 0: the step vanishes, no nan
    assert bandit.log_weights.tolist() == [1620.0, -50.0]


def test_bandit_decay_is_independent_of_lr() -> None:
    """lr 0.2 with the reference's decay 0.9 (not the 1 - lr = 0.8 a tie would give); one
    arm, so that p = 1 and the played arm is known."""
    bandit = ExpWeightsBandit((0.5,), lr=0.2, decay=0.9, window=5,
                              rng=np.random.default_rng(0))
    assert (bandit.lr, bandit.decay) == (0.2, 0.9)
    got = []
    for ret in (10.0, 25.0, 20.0):
        assert bandit.begin_episode() == 0.5
        assert bandit.end_episode(ret) == {"beta": 0.5, "arm": 0, "p_0": 1.0}
        got.append(float(bandit.log_weights[0]))
    # 1: f = 10, window [10]: f~ = 0, so w = 0.9 * 0 + 0 = 0
    # 2: f = 15, window [10, 15]: mean 12.5, std 2.5, f~ = 1; w = 0.9 * 0 + 0.2 * 1 / e^0
    # 3: f = -5, window [10, 15, -5]: mean 20/3, deviations 10/3, 25/3, -35/3, variance
    #    650/9, f~ = (-35/3) / sqrt(650/9) = -35 / sqrt(650) = -1.3728129...;
    #    w = 0.9 * 0.2 = 0.18, then 0.18 + 0.2 * f~ / e^0.18 = 0.18 - 0.27456259 / 1.19721736
    assert got[:2] == [0.0, pytest.approx(0.2, abs=1e-15)]
    assert got[2] == pytest.approx(-0.04933395, abs=1e-8)
    assert got[2] != pytest.approx(0.16 - 0.27456259 / math.exp(0.16), abs=1e-3)  # decay 0.8
    with pytest.raises(ValueError, match="decay"):
        ExpWeightsBandit((0.0,), decay=1.5, rng=np.random.default_rng(0))


# --------------------------------------------------------------------------- SPSA
def hand_spsa(seed: int, returns: list[float], eta: float = 0.1, rho: float = 0.9,
              c: float = 1.0, clip: float = 1.0, init: float | None = None,
              lo: float | None = None, hi: float | None = None) -> list[dict[str, float]]:
    ref = np.random.default_rng(seed)

    def bound(x: float) -> float:
        x = x if lo is None else max(x, lo)
        return x if hi is None else min(x, hi)

    bb = bound(ref.uniform(-1.0, 1.0) if init is None else init)
    window: list[float] = []
    rows = []
    for m, f in enumerate(feedbacks(returns)):
        d = min(max(ref.standard_normal(), -clip), clip)
        beta = bound(bb + c * d)
        fn = hand_norm(window, f)
        g = fn * d / c
        rows.append(dict(beta=beta, beta_bar=bb, delta=d, feedback_norm=fn, grad=g))
        bb = bound((1.0 if m == 0 else rho) * bb + eta * g)
    return rows


def run(controller: OptimismController, returns: list[float]) -> list[dict]:
    rows = []
    for r in returns:
        beta = controller.begin_episode()
        row = controller.end_episode(r)
        assert row.get("beta", 0.0) == beta == controller.current_beta
        rows.append(row)
    return rows


def assert_rows(got: list[dict], want: list[dict]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert list(g) == list(w)
        for key in w:
            assert g[key] == pytest.approx(w[key], rel=1e-12, abs=1e-14), key


def test_spsa_default_uniform_init_and_first_rho_one() -> None:
    spsa = SPSAController(rng=np.random.default_rng(3))
    assert spsa.rho == pytest.approx(0.9)
    rows = run(spsa, RETURNS[:5])
    want = hand_spsa(3, RETURNS[:5])
    assert_rows(rows, want)
    assert -1.0 <= want[0]["beta_bar"] <= 1.0
    # first update: rho = 1 and f~ = 0, so the centre does not move at all
    assert rows[1]["beta_bar"] == rows[0]["beta_bar"]
    # second update decays: beta_bar_3 = 0.9 beta_bar_2 + 0.1 g_2
    assert rows[2]["beta_bar"] == pytest.approx(0.9 * rows[1]["beta_bar"] + 0.1 * rows[1]["grad"])
    # episode 2: f = 15, window [10, 15] -> f~ = 1, g = Delta
    assert rows[1]["feedback_norm"] == pytest.approx(1.0) and rows[1]["grad"] == rows[1]["delta"]


def test_spsa_rho_one_throughout() -> None:
    spsa = SPSAController(eta=0.1, rho=1.0, rng=np.random.default_rng(11))
    rows = run(spsa, RETURNS[:6])
    assert_rows(rows, hand_spsa(11, RETURNS[:6], rho=1.0))
    # plain SPSA ascent: beta_bar_6 = beta_bar_1 + eta * sum of g
    total = rows[0]["beta_bar"] + 0.1 * sum(r["grad"] for r in rows[:5])
    assert rows[5]["beta_bar"] == pytest.approx(total, rel=1e-12)


def test_spsa_fixed_init_c_and_delta_clip() -> None:
    spsa = SPSAController(eta=0.2, c=0.5, delta_clip=0.3, beta_init=0.25,
                          rng=np.random.default_rng(5))
    rows = run(spsa, RETURNS[:5])
    assert_rows(rows, hand_spsa(5, RETURNS[:5], eta=0.2, rho=0.8, c=0.5, clip=0.3, init=0.25))
    assert rows[0]["beta_bar"] == 0.25  # a fixed init makes no draw: Delta_1 is the first
    d1 = float(np.clip(np.random.default_rng(5).standard_normal(), -0.3, 0.3))
    assert rows[0]["delta"] == d1 and rows[0]["beta"] == 0.25 + 0.5 * d1
    assert all(abs(r["delta"]) <= 0.3 for r in rows)
    assert any(abs(r["delta"]) == 0.3 for r in rows)  # the clip is exercised


def test_spsa_beta_bounds_clip_centre_and_beta() -> None:
    kw = dict(eta=1.0, rho=0.5, beta_init=(-1.0, 1.0), beta_min=-0.2, beta_max=0.3)
    spsa = SPSAController(**kw, rng=np.random.default_rng(2))
    rows = run(spsa, RETURNS)
    want = hand_spsa(2, RETURNS, eta=1.0, rho=0.5, lo=-0.2, hi=0.3)
    assert_rows(rows, want)
    assert all(-0.2 <= r["beta"] <= 0.3 and -0.2 <= r["beta_bar"] <= 0.3 for r in rows)
    assert {-0.2, 0.3} <= {r["beta"] for r in rows}  # both bounds bite on beta
    assert {-0.2, 0.3} & {r["beta_bar"] for r in rows}  # and the centre is clipped too


# --------------------------------------------------------------------------- state
def _make(kind: str, seed: int):
    rng = np.random.default_rng(seed)
    if kind == "bandit":
        return ExpWeightsBandit((-1.0, 0.0, 0.5), rng=rng)
    if kind == "spsa":
        return SPSAController(rng=rng)
    return NoController()


@pytest.mark.parametrize("kind", ["bandit", "spsa", "none"])
def test_state_dict_round_trip(kind: str) -> None:
    ctl = _make(kind, 1)
    run(ctl, RETURNS[:3])
    saved = json.loads(json.dumps(ctl.state_dict()))  # plain, JSON-able values
    after = run(ctl, RETURNS[3:6])
    restored = _make(kind, 999)  # different seed: everything must come from the state
    restored.load_state_dict(saved)
    assert run(restored, RETURNS[3:6]) == after
    assert restored.state_dict() == ctl.state_dict()


@pytest.mark.parametrize("kind", ["bandit", "spsa"])
def test_state_dict_mid_episode(kind: str) -> None:
    ctl = _make(kind, 4)
    run(ctl, RETURNS[:2])
    beta = ctl.begin_episode()
    saved = ctl.state_dict()
    row = ctl.end_episode(RETURNS[2])
    restored = _make(kind, 0)
    restored.load_state_dict(saved)
    assert restored.current_beta == beta
    assert restored.end_episode(RETURNS[2]) == row
    assert run(restored, RETURNS[3:5]) == run(ctl, RETURNS[3:5])


def test_misuse_raises() -> None:
    spsa = SPSAController(rng=np.random.default_rng(0))
    with pytest.raises(RuntimeError):
        _ = spsa.current_beta
    with pytest.raises(RuntimeError):
        spsa.end_episode(1.0)
    spsa.begin_episode()
    with pytest.raises(RuntimeError):
        spsa.begin_episode()
    with pytest.raises(ValueError):
        spsa.end_episode(float("nan"))
    with pytest.raises(ValueError):
        ExpWeightsBandit((-1.0, 0.0), rng=np.random.default_rng(0)).load_state_dict(
            spsa.state_dict())


# --------------------------------------------------------------------------- factory
def test_make_controller_from_config() -> None:
    rng = np.random.default_rng(0)
    td3 = make_controller(TrainConfig(algo="td3").resolved(), rng)
    assert type(td3) is NoController and td3.columns == ()
    assert td3.begin_episode() == 0.0 and td3.end_episode(5.0) == {}

    top = make_controller(TrainConfig(algo="top-td3").resolved(), rng)
    assert type(top) is ExpWeightsBandit
    assert top.columns == ("beta", "arm", "p_0", "p_1") and top.arms == (-1.0, 0.0)
    assert (top.lr, top.decay, top.normaliser.window) == (0.1, 0.9, 5)
    other = make_controller(TrainConfig(algo="top-td3", bandit_lr=0.2).resolved(), rng)
    assert (other.lr, other.decay) == (0.2, 0.9)  # the decay does not follow the lr
    other = make_controller(TrainConfig(algo="top-td3", bandit_decay=0.5).resolved(), rng)
    assert (other.lr, other.decay) == (0.1, 0.5)

    ctop = make_controller(TrainConfig(algo="ctop").resolved(), rng)
    assert type(ctop) is SPSAController
    assert ctop.columns == ("beta", "beta_bar", "delta", "feedback_norm", "grad")
    assert (ctop.eta, ctop.rho, ctop.c, ctop.delta_clip) == (0.1, 0.9, 1.0, 1.0)
    assert ctop.beta_min is None and ctop.beta_max is None

    cfg = TrainConfig(algo="ctop", beta_init="0.5", spsa_decay=1.0, beta_max=0.4).resolved()
    fixed = make_controller(cfg, np.random.default_rng(0))
    assert fixed.rho == 1.0 and fixed.beta_bar == 0.4  # the bound clips the initial centre
