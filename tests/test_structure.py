"""The package's shape: data flows one way through the stages, no two modules import each other in a circle, and
no file (but the numba kernels) outgrows one reading."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "hctrl_sumo"
STAGES = {
    "": 0, "errors": 0, "numeric": 0,
    "fileio": 1,
    "paths": 2, "spec": 2, "cluster": 2,
    "maps": 3, "dataset": 3, "vehicle": 3,
    "sim": 4,
    "planning": 5,
    "envs": 6,
    "agents": 7,
    "eval": 8,
    "cli": 9,
}
"""Each top-level module or package of ``hctrl_sumo`` by stage: one imports only from lower stages and itself."""
MAX_LINES = 450
LONGER = {"planning/ilqr_kernels.py"}
"""The numba kernels: one compiled unit, kept in one file."""


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(path: Path) -> set[str]:
    """The ``hctrl_sumo`` modules ``path`` imports, at any depth (in functions too), but not for type checkers."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if _type_checking(child):
                continue
            if isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.add(child.module)
            elif isinstance(child, ast.Import):
                found.update(a.name for a in child.names)
            visit(child)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    return {m for m in found if m == "hctrl_sumo" or m.startswith("hctrl_sumo.")}


def _graph() -> dict[str, set[str]]:
    modules = {_module(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        # ``from hctrl_sumo.x import y`` may name module ``x.y`` or an attribute of ``x``
        graph[name] = {m for m in _imports(path) if m in modules} - {name}
    return graph


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_module_has_a_stage_and_imports_only_from_lower_stages():
    graph = _graph()
    assert {_stage(m) for m in graph} <= set(STAGES), "a new package or top-level module needs a stage"
    # the package itself (``import hctrl_sumo``, which registers the envs) is the entry point, above every stage
    wrong = sorted(f"{m} imports {t}" for m, targets in graph.items() for t in targets
                   if m != "hctrl_sumo" and t != "hctrl_sumo"
                   and _stage(t) != _stage(m) and STAGES[_stage(t)] >= STAGES[_stage(m)])
    assert not wrong, wrong


def test_the_planners_import_nothing_of_the_simulator():
    # a controller (a user's included) plans from a Scene alone: no SUMO behind it, the box geometry below both
    wrong = sorted(f"{m} imports {t}" for m, targets in _graph().items() for t in targets
                   if _stage(m) == "planning" and _stage(t) == "sim")
    assert not wrong, wrong


def test_no_two_modules_import_each_other_in_a_circle():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    circles: list[list[str]] = []

    def walk(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                circles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                walk(nxt, [*path, nxt])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            walk(module, [module])
    assert not circles, circles


def test_no_file_of_the_package_is_over_450_lines():
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert set(long) <= LONGER, long


def test_every_package_says_what_it_does_and_what_it_may_import():
    for init in PACKAGE.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))) or ""
        assert len(doc.split()) >= 8 and "import" in doc, f"{init.parent.name}: {doc!r}"
