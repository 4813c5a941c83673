"""Evaluation hooks: what runs after each evaluation of each active agent of a stack.

A *callback* is any callable that takes an :class:`Evaluation` and returns ``None`` (or
any false value) to let the agent go on, or ``True`` (any true value; a non-empty string
is the reason) to stop that agent, and only that one::

    def prune(event: Evaluation) -> bool:
        trial.report(event.mean, event.env_step)
        return trial.should_prune()

    train(config, out, callbacks=[prune])        # also train_group, Trainer.fresh/resumed

Callbacks are called in their order for every evaluation (an agent's later callbacks too
after an earlier one asked to stop it), in the training process, between env steps: a
callback that raises fails the whole stack, as any other error does.

A stopped agent's final model (``final_model.pt``) is written at the env step of that
evaluation, its status becomes ``"stopped"`` with the reason as message (a terminal state,
done, not failed: ``train --resume`` and a sweep skip it), its env is no longer stepped
and its logs end there; the other agents of the stack go on exactly as without it (each
has its own random streams).

Two built-in callbacks follow from each agent's config (role ``hooks``, see
:mod:`ctoprl.config`) and run before the user's (:func:`builtin_callbacks`), as
Stable-Baselines3's ``EvalCallback`` and ``StopTrainingOnRewardThreshold`` do:

* ``save_best`` (:class:`SaveBest`): ``best_model.pt`` (the format of
  :func:`~ctoprl.training.models.save_model`) is written when an evaluation's mean return
  beats every earlier one of the run. The best mean so far (``Agent.best_eval``, tracked
  whether or not the file is kept) is in every checkpoint, so a resumed run does not
  replace a better best with a worse one.
* ``stop_at_return`` (:class:`StopAtReturn`): an evaluation whose mean return reaches the
  target stops the agent ("reached return R >= target T at env step N").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..config import TrainConfig
from ..options import HookOptions
from ..storage.names import BEST_MODEL


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of one agent of a stack."""

    index: int                    # the agent's index in the stack
    config: TrainConfig           # its config (resolved)
    run_dir: Path                 # its run folder
    env_step: int                 # the env step evaluated at
    mean: float                   # mean return of the evaluation episodes
    std: float                    # their standard deviation
    returns: tuple[float, ...]    # each episode's return
    best: float                   # the best mean of the run so far, this one included
    new_best: bool = False        # this evaluation's mean beat every earlier one
    # writes the agent's networks as they are now to a path (save_model's format)
    save_model: Callable[[Path], None] | None = field(default=None, repr=False)


Callback = Callable[[Evaluation], bool | str | None]


class SaveBest:
    """``--save-best``: ``best_model.pt`` of each new best evaluation; never stops."""

    def __call__(self, event: Evaluation) -> None:
        if event.new_best and event.save_model is not None:
            event.save_model(event.run_dir / BEST_MODEL)


class StopAtReturn:
    """``--stop-at-return T``: stops the agent once an evaluation's mean reaches T."""

    def __init__(self, target: float):
        self.target = float(target)

    def __call__(self, event: Evaluation) -> str | None:
        if event.mean >= self.target:
            return (f"reached return {event.mean:.6g} >= target {self.target:.6g} at env "
                    f"step {event.env_step}")
        return None


def builtin_callbacks(config: TrainConfig) -> list[Callback]:
    """The callbacks an agent's config asks for, in their order: the best model first."""
    callbacks: list[Callback] = []
    hooks = HookOptions.of(config)
    if hooks.save_best:
        callbacks.append(SaveBest())
    if hooks.stop_at_return is not None:
        callbacks.append(StopAtReturn(hooks.stop_at_return))
    return callbacks


def stop_reason(event: Evaluation, callbacks: Sequence[Callback]) -> str | None:
    """Why the agent of ``event`` stops (the callbacks in order, the config's built-ins
    first; all of them are called), or None when it goes on."""
    reasons = []
    for callback in [*builtin_callbacks(event.config), *callbacks]:
        answer = callback(event)
        if isinstance(answer, str):
            if answer:
                reasons.append(answer)
        elif answer:  # True, or any true value (Optuna's should_prune gives numpy's bool)
            name = getattr(callback, "__name__", type(callback).__name__)
            reasons.append(f"stopped by callback {name} at env step {event.env_step}")
    return "; ".join(reasons) if reasons else None


def check_callbacks(callbacks: Sequence[Callback] | None) -> list[Callback]:
    """The callbacks as a list; TypeError for one that cannot be called."""
    callbacks = list(callbacks or [])
    for callback in callbacks:
        if not callable(callback):
            raise TypeError(f"an evaluation callback must be callable, got {callback!r}")
    return callbacks
