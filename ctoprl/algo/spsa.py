"""cTOP's SPSA beyond the paper (SPEC 8.0-8.2): Spall's decaying gains and two-sided pairs.

:class:`ClockedSPSA` runs on the learning clock: an episode begun with ``counted=False``
(it started during the random warm-up) is played at beta_bar, unperturbed, makes no draw
and moves nothing; its row has only ``beta`` and ``beta_bar``. Iteration k = 0, 1, ...
counts the counted episodes, or pairs of them when two-sided.

Draws, in order, all from the generator handed in: at construction beta_bar_0 as
:class:`~ctoprl.algo.controllers.SPSAController` draws it; at the begin of an iteration
Delta_k (bernoulli: ``rng.random() < 0.5`` gives +1, else -1; normal:
clip(``rng.standard_normal()``, -delta_clip, delta_clip)), then, two-sided only, the sign
of the pair's first episode (``rng.random() < 0.5`` gives +1). Nothing else draws.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from .controllers import (
    FeedbackNormaliser,
    OptimismController,
    SPSAController,
    check_bounds,
    clip_beta,
)

SPALL_ALPHA = 0.602  # Spall (1998): a_k's decay exponent
SPALL_GAMMA = 0.101  # Spall (1998): c_k's decay exponent
SCHEDULES = ("ewma", "spall")
PERTURBATIONS = ("normal", "bernoulli")


def perturbation_m2(perturbation: str, delta_clip: float = 1.0) -> float:
    """E[Delta^2] of the perturbation: 1 for bernoulli; for clip(N(0, 1), -a, a) it is
    erf(a / sqrt 2) - 2 a phi(a) + a^2 erfc(a / sqrt 2) (0.5161 for a = 1)."""
    if perturbation == "bernoulli":
        return 1.0
    a = float(delta_clip)
    phi = math.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
    return math.erf(a / math.sqrt(2.0)) - 2.0 * a * phi + a * a * math.erfc(a / math.sqrt(2.0))


class ClockedSPSA(OptimismController):
    """SPSA on beta_bar with the rules of SPEC 8.1 (``schedule`` "spall") and 8.2
    (``sides`` 2), or section 4's ewma update with two-sided pairs.

    Gains of iteration k: under "spall" a_k = max(a / (k + 1 + A)^0.602, lr_min) with
    a = eta (1 + A)^0.602 (so a_0 = eta) and c_k = c / (k + 1)^0.101; under "ewma" eta and
    c. One-sided: beta_k = clip(beta_bar_k + c_k Delta_k), g_k = f~_k Delta_k / (c_k m2).
    Two-sided: the pair plays clip(beta_bar_k +- c_k Delta_k) in the drawn order, then
    d_k = R+ - R-, s_k = sqrt(mean d^2 over the last ``window`` d), g_k = (d_k / s_k)
    Delta_k / (2 c_k m2) (0 when s_k = 0). m2 = E[Delta^2] (:func:`perturbation_m2`).
    Update: "spall" beta_bar + a_k g_k; "ewma" rho beta_bar + eta g_k (rho = 1 on the
    first update); both clipped to [beta_min, beta_max] (None: unbounded).
    """

    name = "spsa-clocked"

    def __init__(
        self,
        schedule: str = "spall",
        sides: int = 1,
        perturbation: str = "bernoulli",
        eta: float = 0.1,
        rho: float | None = None,
        c: float = 1.0,
        delta_clip: float = 1.0,
        stability: float = 0.0,
        lr_min: float = 0.0,
        beta_init: float | tuple[float, float] = (-1.0, 1.0),
        window: int = 5,
        beta_min: float | None = None,
        beta_max: float | None = None,
        *,
        rng: np.random.Generator,
    ) -> None:
        super().__init__()
        if schedule not in SCHEDULES or perturbation not in PERTURBATIONS or sides not in (1, 2):
            raise ValueError(f"no SPSA rule {schedule!r}, {perturbation!r}, sides {sides}")
        if c <= 0 or delta_clip <= 0 or stability < 0 or lr_min < 0:
            raise ValueError("need c > 0, delta_clip > 0, stability >= 0 and lr_min >= 0")
        check_bounds(beta_min, beta_max)
        self.schedule, self.sides, self.perturbation = schedule, int(sides), perturbation
        self.eta, self.c, self.delta_clip = float(eta), float(c), float(delta_clip)
        self.rho = 1.0 - self.eta if rho is None else float(rho)
        self.stability, self.lr_min = float(stability), float(lr_min)
        self.beta_min, self.beta_max, self.rng = beta_min, beta_max, rng
        # beta_bar_0 drawn as section 4's controller draws it
        start = (float(rng.uniform(*beta_init)) if isinstance(beta_init, tuple)
                 else float(beta_init))
        self.beta_bar = self._clip(start)
        self.m2 = perturbation_m2(perturbation, delta_clip)
        self.columns = (SPSAController.columns
                        + (("spsa_a", "spsa_c") if schedule == "spall" else ())
                        + (("pair_sign",) if self.sides == 2 else ()))
        self.k = 0  # iterations done (updates made)
        self.normaliser = FeedbackNormaliser(window)  # one-sided feedback
        self.differences: deque[float] = deque(maxlen=int(window))  # two-sided d_k
        # the iteration in progress: its Delta, the sign of the episode being played, and
        # (two-sided) whether the pair's first episode is done, with its return
        self._delta, self._sign = 0.0, 1
        self._pair_open, self._first_return = False, 0.0

    def gains(self, k: int) -> tuple[float, float]:
        """(a_k, c_k) of iteration ``k``."""
        if self.schedule == "ewma":
            return self.eta, self.c
        a = self.eta * (1.0 + self.stability) ** SPALL_ALPHA
        return (max(a / (k + 1.0 + self.stability) ** SPALL_ALPHA, self.lr_min),
                self.c / (k + 1.0) ** SPALL_GAMMA)

    def _clip(self, x: float) -> float:
        return clip_beta(x, self.beta_min, self.beta_max)

    def _draw_delta(self) -> float:
        if self.perturbation == "bernoulli":
            return 1.0 if self.rng.random() < 0.5 else -1.0
        return float(np.clip(self.rng.standard_normal(), -self.delta_clip, self.delta_clip))

    def _begin(self) -> float:
        if not self.counted:
            return self.beta_bar
        if self.sides == 1:
            self._delta, self._sign = self._draw_delta(), 1
        elif not self._pair_open:
            self._delta = self._draw_delta()
            self._sign = 1 if self.rng.random() < 0.5 else -1
        else:
            self._sign = -self._sign
        return self._clip(self.beta_bar + self._sign * self.gains(self.k)[1] * self._delta)

    def _end(self, episode_return: float) -> dict[str, float]:
        row: dict[str, float] = {"beta": self.current_beta, "beta_bar": self.beta_bar}
        if not self.counted:
            return row
        a_k, c_k = self.gains(self.k)
        row["delta"] = self._delta
        if self.schedule == "spall":
            row.update(spsa_a=a_k, spsa_c=c_k)
        if self.sides == 1:
            feedback = self.normaliser.update(episode_return)
            grad = feedback * self._delta / (c_k * self.m2)
        else:
            row["pair_sign"] = self._sign
            if not self._pair_open:  # beta_bar waits for the pair's second episode
                self._pair_open, self._first_return = True, episode_return
                return row
            feedback = self._pair_feedback(episode_return)
            grad = feedback * self._delta / (2.0 * c_k * self.m2)
        self._step(grad, a_k)
        row.update(feedback_norm=feedback, grad=grad)
        return row

    def _pair_feedback(self, episode_return: float) -> float:
        """d_k / s_k of the pair that ``episode_return``'s episode closes."""
        first, second = self._first_return, episode_return
        d = first - second if self._sign == -1 else second - first  # R+ - R-
        self.differences.append(d)
        self._pair_open = False
        s = math.sqrt(float(np.mean(np.square(np.asarray(self.differences, np.float64)))))
        return d / s if s > 0.0 else 0.0

    def _step(self, grad: float, a_k: float) -> None:
        if self.schedule == "spall":
            self.beta_bar = self._clip(self.beta_bar + a_k * grad)
        else:
            rho = 1.0 if self.k == 0 else self.rho
            self.beta_bar = self._clip(rho * self.beta_bar + self.eta * grad)
        self.k += 1

    def _state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "beta_bar": self.beta_bar, "k": self.k,
                "normaliser": self.normaliser.state_dict(),
                "differences": list(self.differences), "delta": self._delta,
                "sign": self._sign, "pair_open": self._pair_open,
                "first_return": self._first_return}

    def _load(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.beta_bar, self.k = float(state["beta_bar"]), int(state["k"])
        self.normaliser.load_state_dict(state["normaliser"])
        self.differences = deque((float(d) for d in state["differences"]),
                                 maxlen=self.differences.maxlen)
        self._delta, self._sign = float(state["delta"]), int(state["sign"])
        self._pair_open = bool(state["pair_open"])
        self._first_return = float(state["first_return"])
