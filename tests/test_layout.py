"""The package's layout: module imports run one way, and the public API is what callers use."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "qran_jax"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the qran_jax modules it imports (at any depth of its body, lazily or not)."""
    modules = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                base = node.module
                names = [f"{base}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                base, names = None, [a.name for a in node.names]
            else:
                continue
            for target in ([base] if base else []) + names:
                if target in modules and target != name:
                    deps.add(target)
        graph[name] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the graph as a list of nodes, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if dep not in state and (cycle := visit(dep)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_detects_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle():
    graph = import_graph()
    assert {"qran_jax.agent", "qran_jax.engine", "qran_jax.envs.geometry",
            "qran_jax.envs.vision"} <= set(graph)
    # a package's __init__ re-exporting its modules is not a cycle of the modules themselves
    modules_only = {m: {d for d in deps if not PKG.joinpath(*d.split(".")[1:]).is_dir()}
                    for m, deps in graph.items()}
    assert find_cycle(modules_only) is None


def test_imports_stack_one_way():
    graph = import_graph()
    below = {
        "qran_jax.envs.geometry": set(),  # leaves: nothing of the package but validate (and
        "qran_jax.ran": set(),            # EnvParams, for type hints only)
        "qran_jax.controllers": {"qran_jax.agent", "qran_jax.engine", "qran_jax.config"},
        "qran_jax.config": {"qran_jax.agent", "qran_jax.engine"},
        "qran_jax.agent": {"qran_jax.engine", "qran_jax.results", "qran_jax.cli"},
    }
    for module, forbidden in below.items():
        deps = graph[module]
        if not forbidden:
            assert deps <= {"qran_jax.validate", "qran_jax.envs.params"}, (module, deps)
        assert not deps & forbidden, (module, deps & forbidden)
    for module in ("qran_jax.envs.core", "qran_jax.envs.vision", "qran_jax.envs.kinematic"):
        assert not any(d.startswith("qran_jax.") and not d.startswith("qran_jax.envs")
                       and d != "qran_jax.validate" for d in graph[module]), module
