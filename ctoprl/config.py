"""Typed configuration for one training run, with the SPEC's defaults.

Every field is a command-line option (its name in kebab case) and a key of a
``--config`` YAML/JSON file. Fields left at ``None`` take the algorithm's
default from :data:`ALGO_DEFAULTS` when the config is resolved, so that TD3's
25k/25k warm-up and TOP's 25k/1k follow the algorithm without the user having
to know them.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

ALGOS = ("td3", "top-td3", "ctop")


class ConfigError(ValueError):
    """A user-facing configuration problem: reported as one line, exit code 2."""


@dataclass
class TrainConfig:
    # --- run ---
    algo: str = field(default="ctop", metadata={"help": "learner: td3, top-td3 or ctop"})
    env: str = field(default="Hopper-v5", metadata={"help": "Gymnasium env id (Box actions)"})
    seed: int = field(default=0, metadata={"help": "seed of the run (networks, envs, noise)"})
    total_steps: int = field(default=1_000_000, metadata={"help": "env steps to train for"})

    # --- common TD3-family (SPEC section 1) ---
    random_steps: int | None = field(
        default=None,
        metadata={"help": "first env steps with uniform random actions (td3 25000, top 25000)"},
    )
    learning_starts: int | None = field(
        default=None,
        metadata={"help": "updates start once this many steps are stored (td3 25000, top 1000)"},
    )
    batch_size: int = field(default=256, metadata={"help": "minibatch size"})
    gamma: float = field(default=0.99, metadata={"help": "discount"})
    tau: float = field(default=0.005, metadata={"help": "Polyak averaging rate of targets"})
    actor_lr: float = field(default=3e-4, metadata={"help": "Adam learning rate of the actor"})
    critic_lr: float = field(default=3e-4, metadata={"help": "Adam learning rate of the critics"})
    policy_delay: int = field(
        default=2, metadata={"help": "actor and targets update every n-th critic update"}
    )
    exploration_noise: float = field(
        default=0.1, metadata={"help": "std of Gaussian action noise while training"}
    )
    target_noise: float = field(default=0.2, metadata={"help": "std of target policy smoothing"})
    target_noise_clip: float = field(default=0.5, metadata={"help": "clip of smoothing noise"})
    buffer_size: int = field(
        default=1_000_000, metadata={"help": "replay capacity (capped at total steps)"}
    )
    actor_hidden: str | None = field(
        default=None, metadata={"help": "actor hidden sizes, e.g. 256,256 (td3) / 256,256,256"}
    )
    critic_hidden: str | None = field(
        default=None, metadata={"help": "critic hidden sizes (td3 256,256; top 256,256,256)"}
    )

    # --- TOP critics (SPEC section 3) ---
    n_quantiles: int = field(default=50, metadata={"help": "quantiles per TOP critic"})
    kappa: float = field(default=1.0, metadata={"help": "quantile Huber threshold"})
    sigma_eps: float = field(
        default=1e-4, metadata={"help": "added under the sqrt of the belief's sigma"}
    )

    # --- TOP-TD3 bandit (SPEC section 3) ---
    bandit_arms: str = field(default="-1,0", metadata={"help": "beta arms of the bandit"})
    bandit_lr: float = field(
        default=0.1, metadata={"help": "bandit step: w <- (1-lr) w + lr f~/max(exp(w),1e-4)"}
    )
    feedback_window: int = field(
        default=5, metadata={"help": "feedbacks kept to normalise f (bandit and SPSA)"}
    )

    # --- cTOP SPSA (SPEC section 4) ---
    spsa_lr: float = field(default=0.1, metadata={"help": "SPSA step eta"})
    spsa_decay: float | None = field(
        default=None, metadata={"help": "SPSA averaging rho (default 1 - spsa_lr; 1 = plain)"}
    )
    spsa_c: float = field(default=1.0, metadata={"help": "SPSA perturbation size c"})
    spsa_delta_clip: float = field(default=1.0, metadata={"help": "clip of Delta ~ N(0,1)"})
    beta_init: str = field(
        default="uniform(-1,1)", metadata={"help": "initial beta_bar: uniform(a,b) or a number"}
    )
    beta_min: float | None = field(default=None, metadata={"help": "lower bound of beta [ours]"})
    beta_max: float | None = field(default=None, metadata={"help": "upper bound of beta [ours]"})

    # --- evaluation and logging (SPEC sections 5, 7) ---
    eval_every: int = field(default=5000, metadata={"help": "env steps between evaluations"})
    eval_episodes: int = field(default=10, metadata={"help": "episodes per evaluation"})
    log_every: int = field(default=1000, metadata={"help": "env steps between train.csv rows"})
    checkpoint_every: int = field(
        default=50_000,
        metadata={"help": "env steps between checkpoints (also one at the end); each writes "
                          "only the replay data of its interval: < 2%% of training time up to "
                          "~1000 steps/s with 5 agents (bench/checkpoint_cost.py)"},
    )

    # --- execution ---
    compile: bool = field(default=True, metadata={"help": "torch.compile the update"})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda or auto"})
    precision: str = field(default="f32", metadata={"help": "f32 or bf16 hidden-layer matmuls"})
    threads: int | None = field(
        default=None, metadata={"help": "torch threads (default: all cores of this process)"}
    )
    flush_denormal: bool = field(
        default=True,
        metadata={"help": "flush subnormal floats to zero on the CPU (FTZ/DAZ, as JAX and "
                          "TensorFlow do on CPUs): Adam moments of dead units decay into "
                          "subnormals, whose slow arithmetic otherwise costs ~1.4x per update"},
    )

    # ---- derived values --------------------------------------------------
    @property
    def is_top(self) -> bool:
        return self.algo in ("top-td3", "ctop")

    def resolved(self) -> TrainConfig:
        """A copy with every algorithm-dependent default filled in and checked."""
        if self.algo not in ALGOS:
            raise ConfigError(f"unknown algorithm {self.algo!r}; choose one of {', '.join(ALGOS)}")
        defaults = ALGO_DEFAULTS[self.algo]
        out = dataclasses.replace(self)
        for key, value in defaults.items():
            if getattr(out, key) is None:
                setattr(out, key, value)
        if out.spsa_decay is None:
            out.spsa_decay = 1.0 - out.spsa_lr
        out.validate()
        return out

    def validate(self) -> None:
        positive = ("total_steps", "batch_size", "buffer_size", "eval_every", "eval_episodes",
                    "log_every", "policy_delay", "n_quantiles", "feedback_window",
                    "checkpoint_every")
        for name in positive:
            value = getattr(self, name)
            if value is None or value <= 0:
                raise ConfigError(f"--{kebab(name)} must be a positive integer, got {value}")
        for name in ("random_steps", "learning_starts"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ConfigError(f"--{kebab(name)} must be >= 0, got {value}")
        if self.learning_starts is not None and self.batch_size > max(self.learning_starts, 1):
            if self.learning_starts < self.total_steps:
                raise ConfigError(
                    f"--batch-size {self.batch_size} is larger than --learning-starts "
                    f"{self.learning_starts}: the first update would sample more transitions "
                    "than are stored"
                )
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"--gamma must lie in [0, 1], got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"--tau must lie in (0, 1], got {self.tau}")
        for name in ("actor_lr", "critic_lr", "kappa", "spsa_c", "bandit_lr"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"--{kebab(name)} must be positive, got {getattr(self, name)}")
        if self.precision not in ("f32", "bf16"):
            raise ConfigError(f"--precision must be f32 or bf16, got {self.precision!r}")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ConfigError(f"--device must be cpu, cuda or auto, got {self.device!r}")
        if (self.beta_min is not None and self.beta_max is not None
                and self.beta_min > self.beta_max):
            raise ConfigError("--beta-min must not exceed --beta-max")
        parse_sizes(self.actor_hidden, "actor-hidden")
        parse_sizes(self.critic_hidden, "critic-hidden")
        parse_arms(self.bandit_arms)
        parse_beta_init(self.beta_init)

    # ---- serialisation ---------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> TrainConfig:
        known = {f.name for f in fields(cls)}
        types = {f.name: str(f.type) for f in fields(cls)}
        normalised = {}
        for key, value in data.items():
            name = key.replace("-", "_")
            if name not in known:
                raise ConfigError(f"unknown option {key!r} in {source}")
            normalised[name] = _coerce(name, value, types[name], source)
        return cls(**normalised)


def _coerce(name: str, value: Any, annotation: str, source: str) -> Any:
    """A config-file value converted to its field's type, or a one-line ConfigError."""
    if value is None and "None" in annotation:
        return None
    kind = annotation.split("|")[0].strip()
    bad = ConfigError(f"option {name!r} in {source} must be {kind}, got {value!r}")
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if str(value).lower() in ("true", "yes", "1", "false", "no", "0"):
            return str(value).lower() in ("true", "yes", "1")
        raise bad
    if kind == "int":
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise bad from None
        if isinstance(value, bool) or not number.is_integer():
            raise bad
        return int(number)
    if kind == "float":
        try:
            return float(value)
        except (TypeError, ValueError):
            raise bad from None
    return str(value)


# Algorithm-dependent defaults (SPEC sections 2 and 3).
ALGO_DEFAULTS: dict[str, dict[str, Any]] = {
    "td3": dict(random_steps=25_000, learning_starts=25_000,
                actor_hidden="256,256", critic_hidden="256,256"),
    "top-td3": dict(random_steps=25_000, learning_starts=1_000,
                    actor_hidden="256,256,256", critic_hidden="256,256,256"),
    "ctop": dict(random_steps=25_000, learning_starts=1_000,
                 actor_hidden="256,256,256", critic_hidden="256,256,256"),
}


def kebab(name: str) -> str:
    return name.replace("_", "-")


def parse_sizes(text: str | None, option: str = "hidden") -> tuple[int, ...]:
    if text is None:
        return ()
    try:
        sizes = tuple(int(s) for s in str(text).split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--{option} must be comma-separated integers, got {text!r}") from None
    if not sizes or any(s <= 0 for s in sizes):
        raise ConfigError(f"--{option} must be positive integers, got {text!r}")
    return sizes


def parse_arms(text: str) -> tuple[float, ...]:
    try:
        arms = tuple(float(s) for s in str(text).split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--bandit-arms must be comma-separated numbers, got {text!r}") from None
    if not arms:
        raise ConfigError("--bandit-arms needs at least one arm")
    return arms


def parse_beta_init(text: str | float) -> tuple[str, float, float]:
    """``uniform(a,b)`` -> ("uniform", a, b); a number x -> ("fixed", x, x)."""
    s = str(text).strip().replace(" ", "")
    if s.startswith("uniform(") and s.endswith(")"):
        try:
            lo, hi = (float(v) for v in s[len("uniform("):-1].split(","))
        except ValueError:
            raise ConfigError(f"--beta-init: cannot read {text!r}") from None
        if lo > hi:
            raise ConfigError(f"--beta-init: empty interval in {text!r}")
        return ("uniform", lo, hi)
    try:
        x = float(s)
    except ValueError:
        raise ConfigError(f"--beta-init must be uniform(a,b) or a number, got {text!r}") from None
    return ("fixed", x, x)


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a YAML or JSON file of options (keys in snake or kebab case)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - any parse error becomes one line
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"cannot parse config file {str(path)!r}: {first}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(path)!r} must hold a mapping of options")
    return data
