"""Optimism controllers: the host-side choice of beta for each training episode.

The training loop calls ``begin_episode()`` before an episode (it returns the beta held for
every update of that episode) and ``end_episode(R)`` with the episode's undiscounted training
return; the latter updates the controller and returns the ``episodes.csv`` values of the
episode just played, keyed by ``columns``.

* :class:`NoController` - TD3: beta is not used (0.0), no columns.
* :class:`ExpWeightsBandit` - TOP-TD3's exponential-weights bandit over fixed arms (SPEC 3).
* :class:`SPSAController` - cTOP's one-sided SPSA on a continuous beta (SPEC 4).
* :class:`BiasController` - ctop-bias: beta moved against the critic's bias (SPEC 8.3).
* :class:`ctoprl.algo.spsa.ClockedSPSA` - cTOP's SPSA beyond the paper: Spall's gains and
  two-sided pairs (SPEC 8.1, 8.2).

``begin_episode(counted)`` says whether the episode counts for the learning clock (SPEC
8.0: it starts at or after the random warm-up); the rules of SPEC 8 use it, those of
sections 3 and 4 run from the first episode and ignore it.

All randomness comes from the ``numpy.random.Generator`` handed in; each class documents its
draws, so a run is reproducible from its seed and ``state_dict`` captures everything.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np


def _plain(value: Any) -> Any:
    """NumPy containers/scalars -> plain Python, so a state dict is JSON-able."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def check_bounds(beta_min: float | None, beta_max: float | None) -> None:
    """ValueError unless the bounds of beta (None: unbounded) are in order."""
    if beta_min is not None and beta_max is not None and beta_min > beta_max:
        raise ValueError("beta_min must not exceed beta_max")


def clip_beta(x: float, beta_min: float | None, beta_max: float | None) -> float:
    """``x`` within the bounds of beta that are set (None: unbounded on that side)."""
    if beta_min is not None:
        x = max(x, float(beta_min))
    if beta_max is not None:
        x = min(x, float(beta_max))
    return x


class FeedbackNormaliser:
    """Feedback f_m = R_m - R_{m-1} (R_0 = 0), standardised over the last ``window`` feedbacks.

    As in both reference codes, the window includes f_m itself and the std is the population
    one (ddof=0): f~ = (f - mean) / std. With one feedback in the window f~ = f - f = 0 (the
    std divides only once there are >= 2). No epsilon is added; a zero std (all feedbacks in
    the window equal, hence f - mean = 0 as well) gives f~ = 0 instead of 0/0 [ours].
    """

    def __init__(self, window: int = 5) -> None:
        if int(window) < 1:
            raise ValueError(f"feedback window must be >= 1, got {window}")
        self.window = int(window)
        self.prev_return = 0.0
        self.feedbacks: deque[float] = deque(maxlen=self.window)

    def update(self, episode_return: float) -> float:
        """Record the return of the episode just finished and return its normalised feedback."""
        f = float(episode_return) - self.prev_return
        self.prev_return = float(episode_return)
        self.feedbacks.append(f)
        values = np.asarray(self.feedbacks, dtype=np.float64)
        centred = f - float(values.mean())
        if len(values) < 2:
            return centred
        std = float(values.std())
        return centred / std if std > 0.0 else 0.0

    def state_dict(self) -> dict[str, Any]:
        return {"prev_return": self.prev_return, "feedbacks": list(self.feedbacks)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.prev_return = float(state["prev_return"])
        self.feedbacks = deque((float(f) for f in state["feedbacks"]), maxlen=self.window)


class OptimismController:
    """Chooses beta once per training episode; see the module docstring for the protocol.

    ``begin_episode`` and ``end_episode`` must alternate (a misuse raises RuntimeError, since
    it would silently desynchronise the random draws). A state saved mid-episode restores the
    episode in progress, to be finished with ``end_episode``.
    """

    name: str = ""
    columns: tuple[str, ...] = ()

    def __init__(self) -> None:
        self._in_episode = False
        self._beta: float | None = None
        self._counted = True

    @property
    def counted(self) -> bool:
        """Whether the episode in progress (or the last one) counts for the learning clock."""
        return self._counted

    @property
    def current_beta(self) -> float:
        """beta of the episode in progress (or of the last one played)."""
        if self._beta is None:
            raise RuntimeError("current_beta is undefined before the first begin_episode()")
        return self._beta

    def begin_episode(self, counted: bool = True) -> float:
        if self._in_episode:
            raise RuntimeError("begin_episode() called twice without end_episode()")
        self._counted = bool(counted)
        self._beta = float(self._begin())
        self._in_episode = True
        return self._beta

    def end_episode(self, episode_return: float) -> dict[str, float]:
        if not self._in_episode:
            raise RuntimeError("end_episode() called without begin_episode()")
        ret = float(episode_return)
        if not math.isfinite(ret):  # a nan would poison the feedback window for 5 episodes
            raise ValueError(f"episode return must be finite, got {episode_return}")
        row = self._end(ret)
        self._in_episode = False
        return row

    def observe_bias(self, bias: float | None) -> None:
        """The critic bias of the episode in progress, just before it ends (SPEC 8.4):
        a diagnostic for every controller but :class:`BiasController`, which learns from it."""

    def state_dict(self) -> dict[str, Any]:
        base = {"name": self.name, "in_episode": self._in_episode, "beta": self._beta,
                "counted": self._counted}
        return _plain({**base, **self._state()})

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("name") != self.name:
            raise ValueError(f"state of controller {state.get('name')!r}, not {self.name!r}")
        self._in_episode = bool(state["in_episode"])
        self._beta = None if state["beta"] is None else float(state["beta"])
        self._counted = bool(state.get("counted", True))  # saved before the clock: counted
        self._load(state)

    # Subclass hooks: draw this episode's beta / update and build the row / extra state.
    def _begin(self) -> float:
        raise NotImplementedError

    def _end(self, episode_return: float) -> dict[str, float]:
        raise NotImplementedError

    def _state(self) -> dict[str, Any]:
        return {}

    def _load(self, state: dict[str, Any]) -> None:
        pass


class NoController(OptimismController):
    """TD3: no optimism parameter; beta is reported as 0.0 and nothing is logged."""

    name = "none"
    columns = ()

    def __init__(self) -> None:
        super().__init__()
        self._beta = 0.0

    def _begin(self) -> float:
        return 0.0

    def _end(self, episode_return: float) -> dict[str, float]:
        return {}


class ExpWeightsBandit(OptimismController):
    """TOP-TD3's exponential-weights bandit over the beta ``arms`` (SPEC section 3).

    Log-weights w start at 0. ``begin_episode`` computes p = exp(w) / sum exp(w) and makes
    exactly one draw, u = rng.random(); the arm is the first k with u < p_0 + ... + p_k.
    ``end_episode`` makes no draw: with f~ from :class:`FeedbackNormaliser`, only the played
    arm k changes, as in the reference code (the exp uses the already decayed weight):
    w_k <- decay * w_k, then w_k <- w_k + lr * f~ / max(exp(w_k), 1e-4). ``decay`` and
    ``lr`` are independent, with the defaults of the TOP reference's ``ExpWeights``
    (decay 0.9) and of its TOP-TD3 agent (lr 0.1).
    """

    name = "exp-weights"

    def __init__(
        self,
        arms: Sequence[float] = (-1.0, 0.0),
        lr: float = 0.1,
        window: int = 5,
        decay: float = 0.9,
        *,
        rng: np.random.Generator,
    ) -> None:
        super().__init__()
        if len(arms) == 0:
            raise ValueError("the bandit needs at least one arm")
        if not 0.0 <= decay <= 1.0:
            raise ValueError(f"the bandit's decay must lie in [0, 1], got {decay}")
        self.arms = tuple(float(a) for a in arms)
        self.lr = float(lr)
        self.decay = float(decay)
        self.rng = rng
        self.normaliser = FeedbackNormaliser(window)
        self.log_weights = np.zeros(len(self.arms), dtype=np.float64)
        self.columns = ("beta", "arm") + tuple(f"p_{k}" for k in range(len(self.arms)))
        self._arm = 0
        self._probs = self.probabilities()

    def probabilities(self) -> np.ndarray:
        """exp(w) / sum exp(w), shifted by max(w) so that large weights cannot overflow."""
        z = np.exp(self.log_weights - self.log_weights.max())
        return z / z.sum()

    def _begin(self) -> float:
        self._probs = self.probabilities()
        u = self.rng.random()
        # min(): rounding can leave the last cumulative sum a hair below u.
        self._arm = min(int(np.searchsorted(np.cumsum(self._probs), u, side="right")),
                        len(self.arms) - 1)
        return self.arms[self._arm]

    def _end(self, episode_return: float) -> dict[str, float]:
        feedback = self.normaliser.update(episode_return)
        w = self.decay * float(self.log_weights[self._arm])
        with np.errstate(over="ignore"):  # exp(w) = inf only makes the step 0, as it should
            w += self.lr * feedback / max(float(np.exp(w)), 1e-4)
        self.log_weights[self._arm] = w
        row: dict[str, float] = {"beta": self.arms[self._arm], "arm": self._arm}
        row.update({f"p_{k}": float(p) for k, p in enumerate(self._probs)})
        return row

    def _state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "log_weights": self.log_weights,
                "normaliser": self.normaliser.state_dict(), "arm": self._arm,
                "probs": self._probs}

    def _load(self, state: dict[str, Any]) -> None:
        if len(state["log_weights"]) != len(self.arms):
            raise ValueError("saved bandit has a different number of arms")
        self.rng.bit_generator.state = state["rng"]
        self.log_weights = np.asarray(state["log_weights"], dtype=np.float64)
        self.normaliser.load_state_dict(state["normaliser"])
        self._arm = int(state["arm"])
        self._probs = np.asarray(state["probs"], dtype=np.float64)


class SPSAController(OptimismController):
    """cTOP's one-sided SPSA on the centre beta_bar (SPEC section 4).

    Draws, in order: at construction, beta_bar_1 = rng.uniform(lo, hi) when ``beta_init`` is
    the interval ``(lo, hi)`` (no draw for a number); in each ``begin_episode``, one
    Delta_m = clip(rng.standard_normal(), -delta_clip, delta_clip), and beta_m =
    beta_bar_m + c * Delta_m. ``end_episode`` makes no draw: g_m = f~_m * Delta_m / c and
    beta_bar_{m+1} = rho_m * beta_bar_m + eta * g_m, with rho_1 = 1 (as the authors' code)
    and rho_m = rho (default 1 - eta) afterwards. Optional ``beta_min``/``beta_max`` clip
    beta_bar (also beta_bar_1) and beta; g uses the unclipped Delta.
    """

    name = "spsa"
    columns = ("beta", "beta_bar", "delta", "feedback_norm", "grad")

    def __init__(
        self,
        eta: float = 0.1,
        rho: float | None = None,
        c: float = 1.0,
        delta_clip: float = 1.0,
        beta_init: float | tuple[float, float] = (-1.0, 1.0),
        window: int = 5,
        beta_min: float | None = None,
        beta_max: float | None = None,
        *,
        rng: np.random.Generator,
    ) -> None:
        super().__init__()
        if c <= 0 or delta_clip <= 0:  # a clip of 0 makes every Delta, hence g, zero
            raise ValueError(f"need c > 0 and delta_clip > 0, got c={c}, clip={delta_clip}")
        check_bounds(beta_min, beta_max)
        self.eta = float(eta)
        self.rho = 1.0 - self.eta if rho is None else float(rho)
        self.c = float(c)
        self.delta_clip = float(delta_clip)
        self.beta_min = beta_min
        self.beta_max = beta_max
        self.rng = rng
        self.normaliser = FeedbackNormaliser(window)
        if isinstance(beta_init, tuple):
            lo, hi = beta_init
            self.beta_bar = self._clip(float(rng.uniform(lo, hi)))
        else:
            self.beta_bar = self._clip(float(beta_init))
        self.n_updates = 0
        self._delta = 0.0
        self._episode_beta_bar = self.beta_bar

    def _clip(self, x: float) -> float:
        return clip_beta(x, self.beta_min, self.beta_max)

    def _begin(self) -> float:
        self._delta = float(np.clip(self.rng.standard_normal(), -self.delta_clip,
                                    self.delta_clip))
        self._episode_beta_bar = self.beta_bar
        return self._clip(self.beta_bar + self.c * self._delta)

    def _end(self, episode_return: float) -> dict[str, float]:
        feedback = self.normaliser.update(episode_return)
        grad = feedback * self._delta / self.c
        rho = 1.0 if self.n_updates == 0 else self.rho
        self.beta_bar = self._clip(rho * self.beta_bar + self.eta * grad)
        self.n_updates += 1
        return {"beta": self.current_beta, "beta_bar": self._episode_beta_bar,
                "delta": self._delta, "feedback_norm": feedback, "grad": grad}

    def _state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "beta_bar": self.beta_bar,
                "n_updates": self.n_updates, "delta": self._delta,
                "episode_beta_bar": self._episode_beta_bar,
                "normaliser": self.normaliser.state_dict()}

    def _load(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.beta_bar = float(state["beta_bar"])
        self.n_updates = int(state["n_updates"])
        self._delta = float(state["delta"])
        self._episode_beta_bar = float(state["episode_beta_bar"])
        self.normaliser.load_state_dict(state["normaliser"])


class BiasController(OptimismController):
    """ctop-bias: beta_bar moved towards an unbiased critic (SPEC 8.3); no random draw.

    Every episode is played at beta_m = beta_bar_m. Before ``end_episode``, the trainer
    hands in the episode's critic bias b_m with :meth:`observe_bias` (None before the
    learning clock or with no usable step: nothing moves; before the clock the episode's
    row leaves beta_bar empty, SPEC 8.0). Then S = |b_m| on the first
    update, S <- 0.9 S + 0.1 |b_m| after, and beta_bar_{m+1} = clip(beta_bar_m - lr * b_m /
    S, beta_min, beta_max) (no move while S = 0). beta_init and the bounds clip as SPSA's.
    """

    name = "bias"
    columns = ("beta", "beta_bar")
    SCALE_DECAY, SCALE_STEP = 0.9, 0.1  # S <- 0.9 S + 0.1 |b|, as SPEC 8.3 writes it

    def __init__(self, lr: float = 0.05, beta_init: float = 0.0,
                 beta_min: float | None = -2.0, beta_max: float | None = 1.0) -> None:
        super().__init__()
        check_bounds(beta_min, beta_max)
        self.lr, self.beta_min, self.beta_max = float(lr), beta_min, beta_max
        self.beta_bar = self._clip(float(beta_init))
        self.scale = 0.0  # S, the running mean of |b|
        self.n_updates = 0
        self._bias: float | None = None

    def _clip(self, x: float) -> float:
        return clip_beta(x, self.beta_min, self.beta_max)

    def observe_bias(self, bias: float | None) -> None:
        """The critic bias b_m of the episode in progress (or None), before it ends."""
        if bias is not None and not math.isfinite(bias):
            raise ValueError(f"the critic's bias must be finite, got {bias}")
        self._bias = None if bias is None else float(bias)

    def _begin(self) -> float:
        self._bias = None
        return self.beta_bar

    def _end(self, episode_return: float) -> dict[str, float]:
        # beta_bar, a section 8 column, is left empty before the learning clock (SPEC 8.0)
        row = {"beta": self.current_beta, **({"beta_bar": self.beta_bar} if self.counted
                                              else {})}
        b, self._bias = self._bias, None
        if b is not None:
            size = abs(b)
            self.scale = size if self.n_updates == 0 else (
                self.SCALE_DECAY * self.scale + self.SCALE_STEP * size)
            self.n_updates += 1
            if self.scale > 0.0:
                self.beta_bar = self._clip(self.beta_bar - self.lr * b / self.scale)
        return row

    def _state(self) -> dict[str, Any]:
        return {"beta_bar": self.beta_bar, "scale": self.scale, "n_updates": self.n_updates,
                "bias": self._bias}

    def _load(self, state: dict[str, Any]) -> None:
        self.beta_bar = float(state["beta_bar"])
        self.scale = float(state["scale"])
        self.n_updates = int(state["n_updates"])
        self._bias = None if state["bias"] is None else float(state["bias"])
