"""The package's layout: module imports run one way, and the public API is what callers use."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import qran_jax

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
    assert {"qran_jax.run.agent", "qran_jax.run.engine", "qran_jax.tasks.docking.geometry",
            "qran_jax.tasks.docking.vision"} <= set(graph)
    # a package's __init__ re-exporting its modules is not a cycle of the modules themselves
    modules_only = {m: {d for d in deps if not PKG.joinpath(*d.split(".")[1:]).is_dir()}
                    for m, deps in graph.items()}
    assert find_cycle(modules_only) is None


# The layers from the ground up (docs/architecture.md): a module imports only modules of its own
# layer and of those below. Modules at the package's root (cli, reproduce) are the top layer; the
# package's face (qran_jax/__init__.py) may name any layer.
LAYERS = ("base", "learn", "tasks", "run", "study", "viz", "commands")


def layer_of(module: str) -> str:
    """The layer of ``qran_jax.<layer>.<...>`` (a root module's is "commands")."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or parts[1] in LAYERS else "commands"


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Every (module, imported) pair whose import climbs to a higher layer."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    return sorted((m, d) for m, deps in graph.items() if m != "qran_jax" for d in deps
                  if d != "qran_jax" and rank[layer_of(d)] > rank[layer_of(m)])


def test_upward_imports_detects_a_planted_one():
    planted = {"qran_jax.learn.ran": {"qran_jax.base.validate", "qran_jax.run.engine"},
               "qran_jax.run.engine": {"qran_jax.learn.ran"}, "qran_jax.cli": {"qran_jax.viz.plots"}}
    assert upward_imports(planted) == [("qran_jax.learn.ran", "qran_jax.run.engine")]


def test_every_module_sits_in_a_layer():
    for module in import_graph():
        if module != "qran_jax":
            assert layer_of(module) in LAYERS, module


def test_imports_stack_one_way():
    graph = import_graph()
    assert upward_imports(graph) == []
    # within the layers: the leaves, and the order inside run/
    for leaf in ("qran_jax.tasks.docking.geometry", "qran_jax.learn.ran"):
        assert graph[leaf] <= {"qran_jax.base.validate", "qran_jax.tasks.docking.params"}, leaf
    within = {
        "qran_jax.tasks.docking.controllers": {"qran_jax.run.agent", "qran_jax.run.config"},
        "qran_jax.run.config": {"qran_jax.run.agent", "qran_jax.run.engine"},
        "qran_jax.run.agent": {"qran_jax.run.engine", "qran_jax.run.results"},
        "qran_jax.study.claims": {"qran_jax.study.claim_analyses", "qran_jax.study.studies",
                                  "qran_jax.study.report"},
        "qran_jax.study.claim_analyses": {"qran_jax.study.studies", "qran_jax.study.report"},
        "qran_jax.study.studies": {"qran_jax.study.claim_analyses", "qran_jax.study.report"},
    }
    for module, forbidden in within.items():
        assert not graph[module] & forbidden, (module, graph[module] & forbidden)
    assert graph["qran_jax.base.stats"] == set()  # the ground: generic statistics
    # the learner protocol: below every learner, and the learners below the Q-learning step
    assert graph["qran_jax.learn.learner"] == set()
    assert "qran_jax.learn.qlearning" not in graph["qran_jax.learn.approximators"]
    assert {"qran_jax.learn.learner", "qran_jax.learn.approximators"} <= graph[
        "qran_jax.learn.qlearning"]
    # the batch learners: over the linear learners' features, below the Q-learning step
    assert "qran_jax.learn.qlearning" not in graph["qran_jax.learn.batch_learners"]
    assert {"qran_jax.learn.learner", "qran_jax.learn.batch"} <= graph[
        "qran_jax.learn.batch_learners"]
    assert "qran_jax.learn.batch_learners" in graph["qran_jax.learn.qlearning"]
    for module in ("qran_jax.study.verdicts", "qran_jax.study.fmt", "qran_jax.study.measures",
                   "qran_jax.study.provenance", "qran_jax.study.calibration"):
        assert {d for d in graph[module] if d.startswith("qran_jax.study")} <= {
            "qran_jax.study.calibration"}, module
    shared = {"qran_jax.base.validate", "qran_jax.tasks", "qran_jax.tasks.protocol"}
    for module in ("qran_jax.tasks.docking.core", "qran_jax.tasks.docking.vision",
                   "qran_jax.tasks.docking.kinematic"):
        assert all(d.startswith("qran_jax.tasks.docking") or d in shared
                   for d in graph[module]), module
    assert graph["qran_jax.tasks.protocol"] == set()  # what any task implements: no task in it


def test_the_agent_and_the_engine_know_no_task_but_through_the_protocol():
    graph = import_graph()
    for module in ("qran_jax.run.agent", "qran_jax.run.engine"):
        named = {d for d in graph[module] if d.startswith("qran_jax.tasks.")}
        assert named <= {"qran_jax.tasks.protocol"}, (module, named)


def test_flat_names_of_the_last_release_resolve_with_a_warning():
    for old, new in qran_jax._MOVED.items():
        with pytest.warns(DeprecationWarning, match=f"qran_jax.{old} is now qran_jax.{new}"):
            module = getattr(qran_jax, old)
        assert module is importlib.import_module(f"qran_jax.{new}")
    with pytest.raises(AttributeError):
        qran_jax.no_such_module  # noqa: B018
