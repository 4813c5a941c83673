"""The grid of a sweep: what is asked for (:class:`GridSpec`) and every run it holds
(:class:`Grid`), checked before anything is written or started."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..config import NON_NEGATIVE, ConfigError, TrainConfig, learner, learner_names
from ..runs.packing import agent_dir, parse_seeds
from ..runs.request import request_runs
from ..variants import Axis, single_values, variant_name

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's Table 1: 3 algorithms x 3 tasks x 5 seeds, 1M env steps each.
    "table1": {"algos": "td3,top-td3,ctop", "envs": "Hopper-v5,Walker2d-v5,HalfCheetah-v5",
               "seeds": "0-4", "total_steps": 1_000_000, "out": "results/table1"},
    # The DeepMind Control Suite (the dmc extra): the six state-based tasks of PlaNet
    # (Hafner et al. 2019), on which SAC-AE, CURL and DrQ report state-based SAC too, and
    # the most reported DMC set since; 1M env steps each (action repeat 1), as table1;
    # with SAC, the baseline those figures are of.
    "dmc": {"algos": "td3,top-td3,ctop,sac",
            "envs": ",".join(f"dm_control/{t}-v0" for t in (
                "cartpole-swingup", "reacher-easy", "cheetah-run", "finger-spin",
                "walker-walk", "ball_in_cup-catch")),
            "seeds": "0-4", "total_steps": 1_000_000, "out": "results/dmc"},
}
# SPEC section 9: the SAC family on Table 1's tasks, 5 seeds, 1M env steps each.
PRESETS["sac"] = {"algos": "sac,top-sac,ctop-sac", "envs": "Hopper-v5,Walker2d-v5,HalfCheetah-v5",
                  "seeds": "0-4", "total_steps": 1_000_000, "out": "results/sac"}
# A preset's "variants" lists its runs' options (algo included) instead of a product of
# "algos" (ctoprl.variants). "beta": SPEC section 8's ways to learn beta side by side, with
# TOP-TD3's bandit and the paper's cTOP as the baselines, on Table 1's tasks.
PRESETS["beta"] = {
    "variants": [{"algo": "top-td3"}, {"algo": "ctop"},
                 {"algo": "ctop", "spsa_schedule": "spall"},
                 {"algo": "ctop", "spsa_schedule": "spall", "spsa_sides": 2},
                 {"algo": "ctop-bias"}],
    "envs": "Hopper-v5,Walker2d-v5,HalfCheetah-v5", "seeds": "0-4",
    "total_steps": 1_000_000, "out": "results/beta"}


@dataclass
class GridSpec:
    """A sweep as asked for: every run's options (``base``), the config fields given
    explicitly (``given``: they win over a preset's), and the grid's axes as text
    (``None``: the base config's value, or the preset's)."""

    base: TrainConfig
    given: frozenset[str] = field(default_factory=frozenset)
    algos: str | None = None
    envs: str | None = None
    seeds: str | None = None
    preset: str | None = None
    out: str | None = None
    axes: list[Axis] = field(default_factory=list)  # --grid and a config file's grid:


@dataclass
class Grid:
    algos: list[str]
    envs: list[str]
    seeds: list[int]
    base: TrainConfig
    out: Path
    configs: list[TrainConfig]  # resolved, one per (env, variant, seed)
    run_dirs: list[Path]
    variants: list[str] = field(default_factory=list)  # names, in grid order

    @property
    def plain(self) -> bool:
        """No variant but the algorithms: the grid of --algos x --envs x --seeds."""
        return all(c.variant is None for c in self.configs)


def _split(text: str, option: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise ConfigError(f"{option} names nothing")
    dup = sorted({s for s in items if items.count(s) > 1})
    if dup:
        raise ConfigError(f"{option} repeats {', '.join(dup)}")
    return items


def _preset(name: str | None) -> dict[str, Any]:
    if name is None:
        return {}
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def _axis(spec: GridSpec, base: TrainConfig, preset: dict, option: str, name: str) -> str:
    """--algos/--envs/--seeds, else --algo/--env/--seed given, else the preset's."""
    if getattr(spec, option):
        return getattr(spec, option)
    if name in spec.given or option not in preset:
        return str(getattr(base, name))
    return preset[option]


def build_grid(spec: GridSpec) -> Grid:
    """Every input check of a sweep's grid; nothing is written or started."""
    preset = _preset(spec.preset)
    base = spec.base
    NON_NEGATIVE.check("--seed", base.seed)  # before --seeds' parser reads it as text
    if "total_steps" in preset and "total_steps" not in spec.given:
        base = replace(base, total_steps=preset["total_steps"])
    listed = preset.get("variants")
    if listed and (spec.algos or "algo" in spec.given):
        raise ConfigError(f"preset {spec.preset!r} lists its variants; leave --algos out")
    algos = _algos(spec, base, preset)
    envs = _split(_axis(spec, base, preset, "envs", "env"), "--envs")
    seeds = parse_seeds(_axis(spec, base, preset, "seeds", "seed"))
    if any(s < 0 for s in seeds):
        raise ConfigError("--seeds must be non-negative")
    base = replace(base, **single_values(spec.axes))  # the grid's options of every run
    # every run of envs x variants x seeds and every check, as `train`'s (ctoprl.runs.request)
    configs = request_runs(base, algos, seeds, spec.axes, envs, listed)
    out_text = spec.out or preset.get("out")
    if not out_text:
        raise ConfigError("--out is required (or --preset NAME)")
    out = Path(out_text).expanduser().resolve()  # Ray workers get this very path
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output path {str(out)!r} exists and is not a folder")
    return Grid(list(dict.fromkeys(c.algo for c in configs)), envs, seeds, base, out,
                configs, [agent_dir(out, c) for c in configs],
                list(dict.fromkeys(variant_name(c) for c in configs)))


def _algos(spec: GridSpec, base: TrainConfig, preset: dict) -> list[str]:
    listed = preset.get("variants")
    algos = ([str(v.get("algo", base.algo)) for v in listed] if listed
             else _split(_axis(spec, base, preset, "algos", "algo"), "--algos"))
    for a in algos:
        try:
            learner(a)
        except ConfigError:
            raise ConfigError(f"unknown algorithm {a!r} in --algos; choose from "
                              f"{', '.join(learner_names())}") from None
    return algos
