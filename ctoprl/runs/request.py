"""The runs a request names, and their checks: written once for ``ctoprl train``, its
``--resume`` (a ``--grid`` given again) and ``ctoprl sweep``.

:func:`expand_runs` turns a base config, algorithms (or a preset's listed variants), envs,
seeds and a grid's axes into every run's resolved config (through :mod:`ctoprl.variants`:
each point resolved and checked, the options it ignores reset, its variant named; runs a
collapse made equal once); :func:`check_runs` is every check a run gets before any work
(W&B installed where a run tracks, bf16 where it is native or allowed, each env id and its
kwargs); :func:`request_runs` is both. A bad value is one line (ConfigError) before
anything is written.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from ..config import TrainConfig
from ..process.device import check_precision
from ..storage.tracking import require_tracking
from ..training.envs import config_env
from ..variants import Axis, single_values, unique_runs, variant_config, variant_options


def expand_runs(base: TrainConfig, algos: Sequence[str], seeds: Sequence[int],
                axes: Sequence[Axis] = (), envs: Sequence[str] | None = None,
                listed: Sequence[Mapping[str, Any]] | None = None) -> list[TrainConfig]:
    """Every run of envs x variants x seeds, in that order (``envs``: the base's env
    alone by default; the variants: ``algos``, or the ``listed`` variants, times the axes
    with several values; an axis of one value is an option of every run)."""
    base = replace(base, **single_values(axes))
    options = variant_options(algos, axes, listed)
    return unique_runs([variant_config(replace(base, env=e, seed=s), v)
                        for e in (envs or [base.env]) for v in options for s in seeds])


def check_runs(configs: Sequence[TrainConfig], resume: bool = False,
               envs: bool = True) -> None:
    """Every check of the runs before any work, one line each: --wandb without wandb
    installed, bf16 where it is emulated (unless allowed; ``resume``: in a resume's
    words), and (``envs``) an unknown env id, bad kwargs or an unfit env, once per env
    and kwargs."""
    configs = list(configs)
    require_tracking(configs)
    check_precision(configs, resume=resume)
    if envs:
        for c in {(c.env, c.env_kwargs): c for c in configs}.values():
            config_env(c).close()


def request_runs(base: TrainConfig, algos: Sequence[str], seeds: Sequence[int],
                 axes: Sequence[Axis] = (), envs: Sequence[str] | None = None,
                 listed: Sequence[Mapping[str, Any]] | None = None) -> list[TrainConfig]:
    """The runs a request names (:func:`expand_runs`), checked (:func:`check_runs`)."""
    configs = expand_runs(base, algos, seeds, axes, envs, listed)
    check_runs(configs)
    return configs
