"""The package's import graph, read from the source with ``ast`` (nothing is imported):

* no cycle among ``cleanmap_train`` modules through any import, module-level or inside a
  function: a lazy import that closes a loop still makes the two modules depend on each other
  (each piece has one home, below the modules that use it);
* nothing outside ``cleanmap_train.cli`` imports the CLI (the library does not depend on its
  front end); a ``__main__`` module is an entry point (``python -m``), not a library module, and
  no module imports one;
* the lower layers name no plug-in: ``cleanmap_train.train`` and ``cleanmap_train.scoring`` do
  not import ``cleanmap_train.distill`` at any level (it registers itself through entry points).
"""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

import pytest

PACKAGE = "cleanmap_train"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

#: Known function-level imports of a plug-in by a lower layer: (importer, imported).
PLUGIN_IMPORTS_ALLOWED: set[tuple[str, str]] = set()  # none: plug-ins come in through entry points


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def resolve(importer: str, level: int, module: str | None) -> str:
    """The absolute name of ``from <level dots><module> import ...`` inside ``importer``."""
    if level == 0:
        return module or ""
    base = importer.split(".") if is_package(importer) else importer.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def _targets(importer: str, node: ast.Import | ast.ImportFrom) -> set[str]:
    """The package modules an import statement executes: the named module, the packages above it
    (their ``__init__`` runs first) and, for ``from X import name``, the submodule ``X.name``."""
    names: set[str] = set()
    if isinstance(node, ast.Import):
        names = {a.name for a in node.names}
    else:
        base = resolve(importer, node.level, node.module)
        names = {base} | {f"{base}.{a.name}" for a in node.names}
    out = set()
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            prefix = ".".join(parts[:i])
            if prefix in MODULES:
                out.add(prefix)
    # the importer's own enclosing packages are already running; they are not an edge
    return {t for t in out if not importer.startswith(t + ".") and t != importer}


class _Imports(ast.NodeVisitor):
    def __init__(self, importer: str):
        self.importer = importer
        self.module_level: set[str] = set()
        self.function_level: set[str] = set()
        #: imported module -> the first statement importing it: (line, "module level" or "in f()")
        self.where: dict[str, tuple[int, str]] = {}
        self.depth = 0
        self.functions: list[str] = []

    def _function(self, node):
        self.depth += 1
        self.functions.append(getattr(node, "name", "<lambda>"))
        self.generic_visit(node)
        self.functions.pop()
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def _import(self, node):
        targets = _targets(self.importer, node)
        (self.function_level if self.depth else self.module_level).update(targets)
        place = f"in {self.functions[-1]}()" if self.functions else "module level"
        for t in targets:
            self.where.setdefault(t, (node.lineno, place))

    visit_Import = visit_ImportFrom = _import


def imports_of(name: str) -> _Imports:
    visitor = _Imports(name)
    visitor.visit(ast.parse(MODULES[name].read_text(), filename=str(MODULES[name])))
    return visitor


GRAPH = {name: imports_of(name) for name in MODULES}


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph ``edges`` (as a path that returns to its start), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state and (cycle := visit(m)):
                return cycle
        path.pop()
        state[n] = 2
        return None

    for n in sorted(edges):
        if n not in state and (cycle := visit(n)):
            return cycle
    return None


def test_the_parser_sees_the_package():
    assert {"cleanmap_train.train.recipe", "cleanmap_train.scoring.loaders", "cleanmap_train.cli"} <= set(MODULES)
    recipe = GRAPH["cleanmap_train.train.recipe"]
    assert {"cleanmap_train.config", "cleanmap_train.train.kinds"} <= recipe.module_level
    assert "cleanmap_train.scoring.scorer" in GRAPH["cleanmap_train.scoring.loaders"].function_level
    assert resolve("cleanmap_train.cli.train", 1, None) == "cleanmap_train.cli"
    assert resolve("cleanmap_train.cli", 1, "train") == "cleanmap_train.cli.train"


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def describe_cycle(cycle: list[str]) -> str:
    """``a -> b (a.py:12, in f()) -> ...``: each step with the statement that makes it."""
    steps = [cycle[0]]
    for a, b in itertools.pairwise(cycle):
        line, place = GRAPH[a].where[b]
        steps.append(f"{b} ({MODULES[a].relative_to(ROOT.parent)}:{line}, {place})")
    return " -> ".join(steps)


def test_describe_cycle_names_each_import_statement():
    recipe = GRAPH["cleanmap_train.train.recipe"]
    line, place = recipe.where["cleanmap_train.config"]
    assert place == "module level" and line > 0
    assert GRAPH["cleanmap_train.scoring.loaders"].where["cleanmap_train.scoring.scorer"][1].startswith("in ")
    text = describe_cycle(["cleanmap_train.train.recipe", "cleanmap_train.config"])
    assert text == f"cleanmap_train.train.recipe -> cleanmap_train.config (cleanmap_train/train/recipe.py:{line}, module level)"


def test_no_import_cycle_through_any_import():
    """Function-level imports count: ``a`` importing ``b`` inside a function while ``b`` imports
    ``a`` is still a circle (the shared piece belongs in one of them, or below both)."""
    cycle = find_cycle({n: g.module_level | g.function_level for n, g in GRAPH.items()})
    assert cycle is None, f"import cycle: {describe_cycle(cycle)}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_only_the_cli_and_entry_points_import_the_cli(name):
    if name == "cleanmap_train.cli" or name.startswith("cleanmap_train.cli.") or name.endswith(".__main__"):
        return
    g = GRAPH[name]
    found = {t for t in g.module_level | g.function_level if t == "cleanmap_train.cli" or t.startswith("cleanmap_train.cli.")}
    assert not found, f"{name} imports the CLI ({', '.join(sorted(found))})"


def test_no_module_imports_a_main_module():
    found = {(n, t) for n, g in GRAPH.items() for t in g.module_level | g.function_level if t.endswith(".__main__")}
    assert not found


@pytest.mark.parametrize("layer", ["cleanmap_train.train", "cleanmap_train.scoring"])
def test_lower_layers_name_no_plugin(layer):
    found = {(n, t) for n, g in GRAPH.items() if n == layer or n.startswith(layer + ".")
             for t in g.module_level | g.function_level if t.startswith("cleanmap_train.distill")}
    assert found <= PLUGIN_IMPORTS_ALLOWED, sorted(found - PLUGIN_IMPORTS_ALLOWED)
