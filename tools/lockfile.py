"""The lock file: exact versions of every package ``make setup`` installs.

``write PYTHON LOCK``: freeze the environment of the interpreter PYTHON into LOCK (a pip
constraints file). ``write PYTHON LOCK --beside BASE``: only the packages BASE lacks (the
bench extra's lock, ``bench/constraints.txt``, beside the main one). ``check PYTHON LOCK
[LOCK ...]``: exit 1, naming each package, when that environment holds a package the
locks lack or a version other than theirs (a fresh install that drifted from what was
tested). ctoprl itself (installed editable) is left out. The standard library only: this
runs before anything is installed.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

HEADER = """\
# The lock of ctoprl's development environment: exact versions of every package that
# `make setup` installs (pip constraints, `pip install -c constraints.txt`), frozen from an
# environment in which the whole test suite passed. Regenerate with `make lock` (which
# first runs the suite on the newest releases); never edit by hand.
# Frozen {date} with Python {python}.
"""
BESIDE_HEADER = """\
# The lock of the packages that `make bench` adds to the development environment (the
# `bench` extra: SBX and JAX, for bench/throughput.py's side-by-side peer), beside
# constraints.txt. Regenerate with `make lock-bench`; never edit by hand.
# Frozen {date} with Python {python}.
"""


def freeze(python: str) -> dict[str, str]:
    out = subprocess.run([python, "-m", "pip", "freeze", "--all", "--exclude-editable"],
                         check=True, capture_output=True, text=True).stdout
    return parse(out)


def parse(text: str) -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)(\[[^\]]*\])?==(\S+)", line)
        if match is None:
            raise SystemExit(f"lockfile: cannot read the line {line!r}")
        pins[normalise(match.group(1))] = match.group(3)
    pins.pop("ctoprl", None)
    return pins


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def write(python: str, lock: Path, beside: Path | None = None) -> int:
    pins = freeze(python)
    if beside is not None:
        base = parse(beside.read_text())
        pins = {name: version for name, version in pins.items() if name not in base}
    version = subprocess.run([python, "-c", "import platform; print(platform.python_version())"],
                             check=True, capture_output=True, text=True).stdout.strip()
    lines = [f"{name}=={pins[name]}" for name in sorted(pins)]
    header = HEADER if beside is None else BESIDE_HEADER
    lock.write_text(header.format(date=time.strftime("%Y-%m-%d"), python=version)
                    + "\n".join(lines) + "\n")
    print(f"lockfile: wrote {len(lines)} pins to {lock}")
    return 0


def check(python: str, locks: list[Path]) -> int:
    want, have = {}, freeze(python)
    for lock in locks:
        want.update(parse(lock.read_text()))
    problems = [f"{name} {have[name]} is installed but not in the lock" for name in sorted(have)
                if name not in want]
    problems += [f"{name} {have[name]} is installed, the lock says {want[name]}"
                 for name in sorted(have) if name in want and have[name] != want[name]]
    for problem in problems:
        print(f"lockfile: {problem}", file=sys.stderr)
    return 1 if problems else 0


def main(argv: list[str]) -> int:
    usage = "usage: lockfile.py write PYTHON LOCK [--beside BASE] | check PYTHON LOCK [LOCK ...]"
    if len(argv) < 3 or argv[0] not in ("write", "check"):
        print(usage, file=sys.stderr)
        return 2
    command, python, paths = argv[0], argv[1], argv[2:]
    if command == "check":
        return check(python, [Path(p) for p in paths])
    if len(paths) == 1:
        return write(python, Path(paths[0]))
    if len(paths) == 3 and paths[1] == "--beside":
        return write(python, Path(paths[0]), beside=Path(paths[2]))
    print(usage, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
