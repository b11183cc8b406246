"""What ``pip install hctrl-sumo`` brings is what the package imports: every third-party module the package imports
is declared (a dependency or an extra), and what ``import hctrl_sumo`` and the ``hctrl`` command import as they
start needs no extra (Ray and casadi are imported only where their feature is used)."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "hctrl_sumo"


def _name(requirement: str) -> str:
    return re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.-]+", requirement).group(0)).lower()


ENTRY_POINTS = ("hctrl_sumo", "hctrl_sumo.cli", "hctrl_sumo.envs")
"""``import hctrl_sumo``, the ``hctrl`` command (with the modules its subcommands import) and gymnasium's
``--gym-packages hctrl_sumo.envs``."""


def _module(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.Module) -> tuple[set[str], set[str]]:
    """Modules (dotted) imported at the module's top (run on import), and those imported anywhere else."""
    top_nodes = {id(sub) for node in tree.body
                 for sub in (ast.walk(node) if isinstance(node, (ast.Try, ast.If)) else [node])}
    top, nested = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        else:
            continue
        (top if id(node) in top_nodes else nested).update(names)
    return top, nested


def test_every_imported_module_is_declared_and_starting_up_needs_no_extra():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    core = {_name(r) for r in project["dependencies"]}
    extras = {_name(r) for reqs in project["optional-dependencies"].values() for r in reqs if "hctrl-sumo" not in r}
    providers = packages_distributions()
    graph = {_module(p): _imports(ast.parse(p.read_text(), str(p))) for p in sorted(PACKAGE.rglob("*.py"))}

    def dists(module: str) -> set[str]:
        return {_name(d) for d in providers.get(module, [module])}

    third_party = {m.split(".")[0] for top, nested in graph.values() for m in top | nested
                   if m.split(".")[0] not in (*sys.stdlib_module_names, "hctrl_sumo", "__future__")}
    assert {"numpy", "PIL", "cloudpickle", "libsumo"} <= third_party  # the walk sees the package's imports
    undeclared = sorted(m for m in third_party if not dists(m) & (core | extras))
    assert not undeclared, f"imported but not declared: {undeclared}"

    subcommands = [m for module, (_, nested) in graph.items() if module.startswith("hctrl_sumo.cli")
                   for m in nested if m.startswith("hctrl_sumo")]
    seen, todo, at_start = set(), [*ENTRY_POINTS, *subcommands], set()
    while todo:
        module = todo.pop()
        if module in seen or module not in graph:
            continue
        seen.add(module)
        for name in graph[module][0]:
            if name.startswith("hctrl_sumo"):
                todo.append(name)
            elif name.split(".")[0] not in (*sys.stdlib_module_names, "__future__"):
                at_start.add((module, name.split(".")[0]))
    assert {"hctrl_sumo.agents.train", "hctrl_sumo.eval.evaluate", "hctrl_sumo.sim.session"} <= seen
    needs_extra = sorted(f"{m}: {name}" for m, name in at_start if not dists(name) & core)
    assert not needs_extra, f"imported on start-up but only in an extra: {needs_extra}"


def test_sumo_packages_are_pinned_to_one_release():
    # libsumo and traci speak the protocol of the sumo binary of their own release
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = {_name(r): r.split("==", 1)[1].split(";")[0].strip() if "==" in r else None for r in deps
            if _name(r) in ("eclipse-sumo", "libsumo", "sumolib", "traci")}
    assert sorted(pins) == ["eclipse-sumo", "libsumo", "sumolib", "traci"]
    assert None not in pins.values() and len(set(pins.values())) == 1, pins
