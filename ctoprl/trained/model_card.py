"""The model card (README.md) of an export, written from its config.json."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

from ..config import find_learner


def _card_text(algo: str) -> str:
    """What the learner is, with its source: its registry entry's card text."""
    entry = find_learner(algo)
    return entry.card if entry else algo


def _actor_text(spec: dict[str, Any]) -> str:
    """The actor's shape: a deterministic tanh actor, or the SAC family's Gaussian head (a
    spec with a temperature's learning rate: its last layer holds the mean, then log_std)."""
    if "alpha_lr" in spec:
        act = spec["act_dim"]
        return (f"actor {_sizes(spec['obs_dim'], spec['actor_hidden'], 2 * act)} (ReLU; a "
                f"tanh-squashed Gaussian: {_outputs(0, act - 1)} the mean, "
                f"{_outputs(act, 2 * act - 1)} log_std clamped to [-20, 2]; the policy acts "
                "by tanh(mean))")
    return (f"actor {_sizes(spec['obs_dim'], spec['actor_hidden'], spec['act_dim'])} (ReLU, "
            "tanh output)")


def _outputs(first: int, last: int) -> str:
    """``output 0`` or ``outputs 0-2``: a range of the actor's outputs."""
    return f"output {first}" if first == last else f"outputs {first}-{last}"


def command_text(argv: Any) -> str | None:
    """The recorded command line as one would type it (``ctoprl ...`` for ctoprl's own
    entry points, wherever they were installed), or None if none was recorded."""
    if not isinstance(argv, list) or not argv or not all(isinstance(a, str) for a in argv):
        return None
    program = Path(argv[0])
    if program.name == "ctoprl" or (program.name == "__main__.py"
                                    and program.parent.name == "ctoprl"):
        return shlex.join(["ctoprl", *argv[1:]])
    return shlex.join(argv)


def _score(config: dict[str, Any]) -> str:
    found = config.get("evaluation")
    if not found:
        return "none recorded at or before this step"
    return (f"{found['return_mean']:.2f} ± {found['return_std']:.2f} over "
            f"{found['episodes']} episode(s) at env step {found['env_step']} "
            "(evals.csv of the run; deterministic policy)")


def _versions(found: Any) -> str:
    if not isinstance(found, dict) or not found:
        return "not recorded"
    return ", ".join(f"{name} {version}" for name, version in found.items())


def _sizes(inputs: int, hidden: list[int], out: int) -> str:
    return "-".join(str(n) for n in (inputs, *hidden, out))


def _facts(config: dict[str, Any]) -> list[tuple[str, str]]:
    spec, source, training = config["spec"], config["source"], config["training"]
    trained = training.get("versions") or {}
    env_versions = ", ".join(f"{name} {trained[name]}" for name in ("gymnasium", "mujoco")
                             if name in trained)
    critic_out = spec["n_quantiles"] if spec["kind"] == "top" else 1
    nets = (f"{_actor_text(spec)}; two critics "
            f"{_sizes(spec['obs_dim'] + spec['act_dim'], spec['critic_hidden'], critic_out)}"
            + (f" ({critic_out} quantiles)" if spec["kind"] == "top" else "")
            + ("; with their target networks" if "alpha_lr" not in spec
               else "; with the critics' targets (SAC has no target actor)"))
    step = (f"{config['env_step']} (the final model)" if source["kind"] == "final model"
            else f"{config['env_step']} (checkpoint {source['file']}; the run was set to "
                 f"{source['total_steps']})")
    return [
        ("algorithm", f"`{config['algo']}`: {_card_text(config['algo'])}"),
        ("environment", f"`{config['env']}`" + (f" ({env_versions})" if env_versions else "")),
        ("seed", str(config["seed"])),
        ("env steps", step),
        ("evaluation", _score(config)),
        ("networks", nets),
        ("trained with", _versions(trained)),
        ("git revision", str(training.get("git_revision") or "not recorded")),
        ("trained", str(training.get("created") or "not recorded")),
        ("exported with", _versions(config["versions"])),
    ]


def model_card(config: dict[str, Any], tensor_names: list[str]) -> str:
    """README.md of an export: what the model is, how it was made and scored, how to use it."""
    lines = [f"# {config['algo']} on {config['env']}, seed {config['seed']}", "",
             "A deterministic policy for continuous control trained with ctoprl, "
             "exported with its critics for sharing.", "", "| | |", "|---|---|"]
    lines += [f"| {key} | {value} |" for key, value in _facts(config)]
    command = command_text(config["training"].get("command"))
    lines += ["", "## How it was trained", ""]
    lines += (["The command line of the process that trained the run:", "", "```bash",
               command, "```"] if command else
              ["The command was not recorded (the run predates ctoprl recording it); "
               "`config.json` holds every option of the run."])
    for resume in config["training"].get("resumed") or []:
        text = command_text(resume.get("command"))
        if text:
            lines += ["", f"Resumed at env step {resume.get('env_step')}:", "", "```bash",
                      text, "```"]
    lines += ["", "## Use", "", "```python", "import ctoprl", "",
              'policy = ctoprl.load_policy("path/to/this/folder")',
              "action = policy(observation)   # in the env's action bounds", "```", "",
              "```bash", "ctoprl evaluate path/to/this/folder --episodes 10", "```", "",
              "## Files", "",
              "- `model.safetensors`: the networks as named tensors "
              f"({len(tensor_names)}: `actor.<i>.weight` `[in, out]`, `actor.<i>.bias`, "
              "`critic1.*`, `critic2.*` and "
              + ("the critics' `*_target` copies (SAC has no target actor)"
                 if "alpha_lr" in config["spec"] else "the `*_target` copies")
              + "); a layer computes "
              "`x @ weight + bias`); safetensors holds no code.",
              "- `config.json`: the resolved config, the learner spec, the env's action "
              "bounds, the evaluation and the versions.", ""]
    return "\n".join(lines)
