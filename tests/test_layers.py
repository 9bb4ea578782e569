"""The import graph of ``src/coalform``: no cycle, and no layer importing from a layer above it.

Every import statement counts, wherever it sits (module level, inside a function, under
``TYPE_CHECKING``): a function-local import is still a dependency, only a later one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "coalform"


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted((SRC / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _imports(name: str) -> set[str]:
    """The coalform modules ``name`` imports: ``from a.b import c`` is ``a.b.c`` when that is a
    module, else ``a.b``."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    here = name if _is_package(name) else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [
                f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base
                for alias in node.names
            ]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:  # ``import a.b.c`` of a non-module name
                target = target.rpartition(".")[0]
            if target.startswith(PACKAGE) and target != name:
                found.add(target)
    return found


GRAPH = {name: _imports(name) for name in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[frozenset[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(frozenset(component))
    return out


def test_the_cycle_finder_finds_cycles() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [frozenset({"a", "b", "c"})]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_function_local_imports() -> None:
    # ``check_algorithm``'s registry look-up sits inside a function
    assert "coalform.algorithms.registry" in GRAPH["coalform.testing.suite"]


def test_no_import_cycle() -> None:
    cycles = [sorted(c) for c in _cycles(GRAPH)]
    assert not cycles, f"import cycles: {cycles}"


def _layer(module: str) -> str:
    """A module's layer: its package or module directly under ``coalform``."""
    return ".".join(module.split(".")[:2])


def test_no_cycle_between_layers() -> None:
    # ``coalform/__init__.py`` is the public facade above every layer: left out
    layers: dict[str, set[str]] = {_layer(m): set() for m in GRAPH if m != PACKAGE}
    for module, targets in GRAPH.items():
        if module != PACKAGE:
            layers[_layer(module)] |= {_layer(t) for t in targets if t != PACKAGE} - {
                _layer(module)
            }
    cycles = [sorted(c) for c in _cycles(layers)]
    assert not cycles, f"layers importing each other: {cycles}"


# The layers of docs/architecture.md, top to bottom: a layer imports only from layers below it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("coalform.cli",),
    ("coalform.analysis", "coalform.testing"),
    ("coalform.experiments", "coalform.swarm"),
    ("coalform.dynamics",),
    ("coalform.pipeline", "coalform.options"),
    ("coalform.scenario",),
    ("coalform.algorithms", "coalform.survivors"),
    ("coalform.network", "coalform.optimum"),
    ("coalform.outcome", "coalform.seeding", "coalform.limits", "coalform.stability"),
    ("coalform.allocation",),
    ("coalform.problem",),
    ("coalform.output", "coalform.readonly"),
    ("coalform.arrays", "coalform.errors", "coalform.console"),
)


def test_every_layer_imports_only_from_layers_below() -> None:
    rank = {layer: i for i, band in enumerate(LAYERS) for layer in band}
    unranked = sorted({_layer(m) for m in GRAPH if m != PACKAGE} - set(rank))
    assert not unranked, f"not in LAYERS (nor in docs/architecture.md): {unranked}"
    upward = sorted(
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        if m != PACKAGE
        for t in targets
        if t != PACKAGE and _layer(t) != _layer(m) and rank[_layer(t)] <= rank[_layer(m)]
    )
    assert not upward, upward


def _below(prefix: str) -> set[str]:
    return {m for m in MODULES if m == prefix or m.startswith(prefix + ".")}


@pytest.mark.parametrize(
    ("layer", "above"),
    [
        # the optimum sits below the algorithms, the engine and the pipeline
        ("coalform.optimum", ("coalform.algorithms", "coalform.network", "coalform.pipeline")),
        # the array helpers are the bottom layer
        ("coalform.arrays", ("coalform",)),
        # the engine knows nothing of the algorithms or the optimum
        ("coalform.network", ("coalform.algorithms", "coalform.optimum", "coalform.pipeline")),
        ("coalform.problem", ("coalform.algorithms", "coalform.optimum", "coalform.network")),
        ("coalform.allocation", ("coalform.algorithms", "coalform.optimum", "coalform.network")),
        # within the problem: model < format < the codecs < files; the codecs apart
        ("coalform.problem.model", ("coalform.problem",)),
        (
            "coalform.problem.format",
            (
                "coalform.problem.json_codec",
                "coalform.problem.parquet_codec",
                "coalform.problem.io",
                "coalform.problem.generate",
            ),
        ),
        ("coalform.problem.json_codec", ("coalform.problem.parquet_codec", "coalform.problem.io")),
        ("coalform.problem.parquet_codec", ("coalform.problem.json_codec", "coalform.problem.io")),
        # the grid model knows no file, no runner and no store
        (
            "coalform.experiments.grid",
            (
                "coalform.experiments.grid_toml",
                "coalform.experiments.runner",
                "coalform.experiments.store",
            ),
        ),
    ],
)
def test_no_layer_imports_from_above(layer: str, above: tuple[str, ...]) -> None:
    forbidden = set().union(*(_below(a) for a in above)) - _below(layer)
    bad = sorted(f"{m} -> {t}" for m in _below(layer) for t in GRAPH[m] if t in forbidden)
    assert not bad, bad
