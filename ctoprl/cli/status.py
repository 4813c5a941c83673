"""``ctoprl status RUN_DIR``: state, env steps, last score and checkpoint of each agent."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import ConfigError
from ..runs.manifest import run_agent_dirs
from ..storage.checkpoints import list_checkpoints
from ..storage.runfolder import RunState, effective_state, read_status


def add_status_parser(sub) -> argparse.ArgumentParser:
    st = sub.add_parser("status", help="state, steps, score and checkpoint of a run's agents")
    st.add_argument("run_dir", help="a run folder (solo, or the --out of a multi-agent run)")
    st.set_defaults(func=cmd_status)
    return st


def _row(run: Path, d: Path) -> tuple[str, ...]:
    status = read_status(d) or {}
    state = effective_state(status) if status else "not started"
    steps = f"{status.get('env_step', 0)}/{status.get('total_steps', '?')}" if status else "-"
    last = status.get("last_eval")
    score = f"{last:.1f}" if isinstance(last, (int, float)) and last == last else "-"
    found = list_checkpoints(d)
    ckpt = f"step {found[0][0]}" if found else "-"
    label = "." if d == run else str(d.relative_to(run)) if d.is_relative_to(run) else str(d)
    message = str(status.get("message") or "")
    if state == RunState.INTERRUPTED and status.get("state") == RunState.RUNNING:
        message = message or f"process {status.get('pid')} is gone"
    return label, state, steps, score, ckpt, message


def cmd_status(args: argparse.Namespace) -> int:
    """Per agent: state, env steps done, last evaluation score and last checkpoint."""
    run = Path(args.run_dir)
    if not run.is_dir():
        raise ConfigError(f"run folder {str(run)!r} does not exist")
    rows = [("agent", "state", "env steps", "last eval", "last checkpoint", "message")]
    rows += [_row(run, d) for d in run_agent_dirs(run)]
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)) + "  " + r[-1])
    return 0
