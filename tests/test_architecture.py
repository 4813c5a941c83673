"""The package's shape: imports run one way, and modules and functions stay small.

Every import of a ctoprl module by another (at module level or inside a function) is an
edge of the import graph; the graph must have no cycle. A function-level import is allowed
only for a heavy optional dependency (listed in OPTIONAL_IMPORTS), and each such import
carries a comment on its line or the line above that says why.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ctoprl"
# Heavy or optional packages that may be imported inside a function, so that importing
# ctoprl (or a command that does not need them) does not pay for them.
OPTIONAL_IMPORTS = {"ray", "matplotlib", "torch.utils.tensorboard", "tensorboard", "tqdm",
                    "wandb", "optuna", "safetensors", "imageio", "ctypes", "fcntl", "scipy"}
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60
# The compiled update is one function by design: torch.compile traces it whole.
LONG_FUNCTIONS_ALLOWED = {"ctoprl.algo.learner.make_update_fn"}


@functools.cache
def parsed(path: Path) -> ast.Module:
    """The syntax tree of ``path``, parsed once for every test (they only read it)."""
    return ast.parse(path.read_text())


def modules() -> dict[str, Path]:
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = package[:len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str, path: Path, known: set[str]):
    """(target module, line, inside a function) for each import in ``module``."""
    tree = parsed(path)
    inside: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = resolve(module, path, node)
            # `from . import x` names a submodule x where one exists
            names = [f"{target}.{a.name}" if f"{target}.{a.name}" in known else target
                     for a in node.names]
        else:
            continue
        for name in names:
            yield name, node.lineno, id(node) in inside


def type_checking_lines(path: Path) -> set[int]:
    """Lines inside ``if TYPE_CHECKING:`` blocks (imports for annotations only)."""
    lines: set[int] = set()
    for node in ast.walk(parsed(path)):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for n in node.body:
                lines.update(range(n.lineno, (n.end_lineno or n.lineno) + 1))
    return lines


def graph() -> dict[str, set[str]]:
    mods = modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for module, path in mods.items():
        skip = type_checking_lines(path)
        for target, line, _ in imports(module, path, set(mods)):
            if line in skip:
                continue
            while target and target not in mods:  # ctoprl.a.b.name -> ctoprl.a.b
                target = target.rpartition(".")[0]
            if target and target != module and target.startswith("ctoprl"):
                # importing ctoprl.a.b runs ctoprl.a's __init__ too, but that is the
                # package's own business: an edge to the named module is what counts
                edges[module].add(target)
    return edges


@pytest.fixture(scope="module")
def edges() -> dict[str, set[str]]:
    """The import graph, walked once for the tests that read it."""
    return graph()


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_find_cycle_sees_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_import_graph_has_no_cycle(edges) -> None:
    assert sum(len(v) for v in edges.values()) > 20  # the walk sees the package's imports
    cycle = find_cycle(edges)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_function_level_imports_are_only_optional_heavy_packages() -> None:
    mods = modules()
    bad = []
    for module, path in mods.items():
        lines = path.read_text().splitlines()
        for target, line, inside in imports(module, path, set(mods)):
            if not inside:
                continue
            allowed = any(target == o or target.startswith(o + ".") for o in OPTIONAL_IMPORTS)
            said = "#" in lines[line - 1] or lines[line - 2].strip().startswith("#")
            if not allowed or not said:
                bad.append(f"{module}:{line} imports {target} inside a function"
                           + ("" if allowed else " (not an optional heavy package)")
                           + ("" if said else " without a comment"))
    assert not bad, "\n".join(bad)


def test_modules_stay_under_the_size_limit() -> None:
    long = {m: len(p.read_text().splitlines()) for m, p in modules().items()}
    assert {m: n for m, n in long.items() if n > MAX_MODULE_LINES} == {}


def test_functions_stay_short() -> None:
    too_long = []
    for module, path in modules().items():
        tree = parsed(path)
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                name = f"{module}.{node.name}"
                if n > MAX_FUNCTION_LINES and name not in LONG_FUNCTIONS_ALLOWED:
                    too_long.append(f"{name} ({n} lines)")
    assert not too_long, ", ".join(too_long)


@pytest.mark.parametrize("layer, forbidden", [
    ("ctoprl.errors", ("ctoprl.config", "ctoprl.hardware", "ctoprl.algo", "ctoprl.storage",
                       "ctoprl.training", "ctoprl.runs", "ctoprl.sweep", "ctoprl.report",
                       "ctoprl.cli")),
    ("ctoprl.options", ("ctoprl.config", "ctoprl.learners", "ctoprl.variants",
                        "ctoprl.hardware", "ctoprl.algo", "ctoprl.storage", "ctoprl.process",
                        "ctoprl.training", "ctoprl.trained", "ctoprl.runs", "ctoprl.sweep",
                        "ctoprl.report", "ctoprl.cli")),
    ("ctoprl.hardware", ("ctoprl.config", "ctoprl.algo", "ctoprl.storage", "ctoprl.training",
                         "ctoprl.runs", "ctoprl.sweep", "ctoprl.report", "ctoprl.cli")),
    ("ctoprl.variants", ("ctoprl.hardware", "ctoprl.algo", "ctoprl.storage",
                         "ctoprl.training", "ctoprl.runs", "ctoprl.sweep", "ctoprl.report",
                         "ctoprl.cli")),
    ("ctoprl.algo", ("ctoprl.config", "ctoprl.storage", "ctoprl.training", "ctoprl.runs",
                     "ctoprl.sweep", "ctoprl.report", "ctoprl.cli")),
    ("ctoprl.storage", ("ctoprl.training", "ctoprl.runs", "ctoprl.sweep", "ctoprl.report",
                        "ctoprl.cli")),
    ("ctoprl.process", ("ctoprl.algo", "ctoprl.storage", "ctoprl.training", "ctoprl.trained",
                        "ctoprl.runs", "ctoprl.sweep", "ctoprl.report", "ctoprl.cli")),
    ("ctoprl.training", ("ctoprl.trained", "ctoprl.runs", "ctoprl.sweep", "ctoprl.report",
                         "ctoprl.cli")),
    ("ctoprl.trained", ("ctoprl.runs", "ctoprl.sweep", "ctoprl.report", "ctoprl.cli")),
    ("ctoprl.runs", ("ctoprl.sweep", "ctoprl.report", "ctoprl.cli")),
    ("ctoprl.sweep", ("ctoprl.report", "ctoprl.cli")),
    ("ctoprl.report", ("ctoprl.training", "ctoprl.runs", "ctoprl.sweep", "ctoprl.cli")),
])
def test_layers_import_downwards_only(layer: str, forbidden: tuple[str, ...], edges) -> None:
    members = [m for m in edges if m == layer or m.startswith(layer + ".")]
    assert members, f"no package {layer}"
    up = [f"{m} -> {t}" for m in members for t in edges[m]
          if any(t == f or t.startswith(f + ".") for f in forbidden)]
    assert not up, "\n".join(up)


# Where a learner may be named by its string: the registry and the learners' own modules,
# the pure algorithm, and as data the sweep's presets and the paper's published figures.
LEARNER_MODULES = ("ctoprl.learners", "ctoprl.algo")
LEARNER_DATA = {"ctoprl.sweep.grid": {"PRESETS"}, "ctoprl.report.table": {"PAPER_TABLE"},
                "ctoprl.report.reference": {"PUBLISHED_LEARNER"}}


def builtin_learners() -> set[str]:
    from ctoprl.learners import entries

    return {e.name for e in entries() if e.controller.__module__.startswith("ctoprl.")}


def learner_strings(module: str, path: Path, names: set[str]) -> list[str]:
    """``module:line 'name'`` for each string constant that is a learner's name, outside
    the assignments of the module's allowed data (LEARNER_DATA)."""
    tree = parsed(path)
    allowed: set[int] = set()
    for node in ast.walk(tree):
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(getattr(t.value if isinstance(t, ast.Subscript) else t, "id", None)
               in LEARNER_DATA.get(module, ()) for t in targets):  # NAME = or NAME[k] =
            allowed.update(id(n) for n in ast.walk(node))
    return [f"{module}:{node.lineno} {node.value!r}" for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and node.value in names and id(node) not in allowed]


def test_learner_strings_finder_sees_a_name(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text('PRESETS = {"a": "ctop"}\nif algo == "td3":\n    pass\n'
                      'PRESETS["b"] = ["ctop"]\n')
    assert learner_strings("ctoprl.sweep.grid", source, {"ctop", "td3"}) == [
        "ctoprl.sweep.grid:2 'td3'"]
    assert learner_strings("ctoprl.x", source, {"ctop"}) == [
        "ctoprl.x:1 'ctop'", "ctoprl.x:4 'ctop'"]


def test_only_the_registry_and_the_learners_name_a_learner() -> None:
    names = builtin_learners()
    assert names >= {"td3", "top-td3", "ctop", "ctop-bias"}
    found = [hit for module, path in modules().items()
             if not any(module == m or module.startswith(m + ".") for m in LEARNER_MODULES)
             for hit in learner_strings(module, path, names)]
    assert not found, "a learner named outside the registry:\n" + "\n".join(found)


def test_the_registry_imports_nothing_above_it(edges) -> None:
    # the registry and the learners' modules: the pure algorithm, the config's readers
    # of text values, the typed parts of a run's options and the errors, nothing that
    # imports the config
    allowed = ("ctoprl.learners", "ctoprl.algo", "ctoprl.config_values", "ctoprl.options",
               "ctoprl.errors")
    members = [m for m in edges if m == "ctoprl.learners" or m.startswith("ctoprl.learners.")]
    assert len(members) >= 5
    up = [f"{m} -> {t}" for m in members for t in edges[m]
          if not any(t == a or t.startswith(a + ".") for a in allowed)]
    assert not up, "\n".join(up)
    # the registry itself: the errors and the typed parts (an entry's default family
    # part), which read text values alone
    registry = edges["ctoprl.learners.registry"]
    assert registry <= {"ctoprl.errors", "ctoprl.options"}, registry
    assert edges["ctoprl.options"] <= {"ctoprl.config_values", "ctoprl.errors"}
