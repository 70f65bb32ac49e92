"""The package's import graph, read from its `import` statements (function-level
imports included): no module imports itself through others, none takes another
module's private names, and the subpackages import one way (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "headfit"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> tuple[dict[str, set[str]], list[tuple[str, str, str]]]:
    """module (dotted) -> the package modules it imports; and (importer, module,
    name) of every private name imported from another module."""
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {_module_name(p) for p in paths}
    graph: dict[str, set[str]] = {}
    private = []
    for path in paths:
        me = _module_name(path)
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                if not node.module.startswith("headfit"):
                    continue
                for a in node.names:  # `from headfit.fit import stages` names a module
                    sub = f"{node.module}.{a.name}"
                    if sub in modules:
                        deps.add(sub)
                    else:
                        deps.add(node.module)
                        if a.name.startswith("_") and not a.name.endswith("__"):
                            private.append((me, node.module, a.name))
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("headfit.")}
        graph[me] = {d for d in deps if d in modules} - {me}
    return graph, private


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (as a path a -> ... -> a), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return path[path.index(w) :] + [w]
            if w not in state and (found := visit(w)):
                return found
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v)):
            return found
    return None


def test_find_cycle_sees_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_package_has_no_import_cycle():
    graph, _ = import_graph()
    # the graph is read: the fit's stages use the shared foundations
    assert (
        len(graph) > 50
        and {"headfit.core.atomic", "headfit.core.cameras"} <= graph["headfit.fit.stage1"]
    )
    assert find_cycle(graph) is None


def test_no_module_takes_another_modules_private_names():
    _, private = import_graph()
    assert private == []


# The parts of the pipeline, from what everything uses up to what uses everything:
# a part imports only the parts before it (and itself).
PART_ORDER = ("core", "capture", "models", "faces", "recon", "fit", "synth", "evaluate", "texture")


def test_the_parts_import_one_way():
    graph, _ = import_graph()
    rank = {p: i for i, p in enumerate(PART_ORDER)}
    upward = []
    for mod, deps in graph.items():
        part = mod.split(".")[1] if mod.count(".") >= 1 else None
        # headfit.cli (and the package root) use everything
        if part not in rank:
            continue  # the CLI and the package root use everything
        for d in deps:
            other = d.split(".")[1] if d.count(".") >= 1 else None
            if other in rank and rank[other] > rank[part]:
                upward.append(f"{mod} -> {d}")
    assert upward == []
