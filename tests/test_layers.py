"""The package's layers: reading a config imports no Ray, no module imports, directly or
through others, a module that imports it back, and each lower layer (the shared utilities,
envs, learning, reporting) reaches nothing above it (module-level and function-level
imports, followed through every module they reach)."""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "byot_ray"


@pytest.mark.subprocess
def test_loading_every_shipped_config_imports_no_ray():
    # a fresh interpreter: another test's imports would hide one made by loading a config
    code = ("import sys\n"
            "from pathlib import Path\n"
            "from byot_ray.config import load_config\n"
            "configs = sorted(Path('configs').glob('*.yaml'))\n"
            "assert configs\n"
            "for path in configs:\n"
            "    load_config(path)\n"
            "ray = sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.'))\n"
            "assert not ray, ray[:5]\n"
            "print(len(configs))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert int(r.stdout.split()[-1]) == len(list((ROOT / "configs").glob("*.yaml")))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.lru_cache(maxsize=1)
def _imports() -> dict[str, list[tuple[str, int]]]:
    """``{module: [(imported name, line)]}``, every import statement of the package
    wherever it stands (module top, function, class), relative imports resolved; a
    ``from a import b`` gives ``a`` and ``a.b``."""
    out = {}
    for path in PACKAGE.rglob("*.py"):
        module = _module_name(path)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        found = out.setdefault(module, [])
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [(a.name, node.lineno) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                found += [(base, node.lineno)] + [(f"{base}.{a.name}", node.lineno) for a in node.names]
    return out


def import_graph() -> dict[str, dict[str, int]]:
    """``{module: {imported module of the package: line}}``, every import statement of
    the package counted wherever it stands (module top, function, class)."""
    imports = _imports()

    def resolve(name: str) -> str | None:
        while name and name not in imports:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for module, targets in imports.items():
        edges = graph.setdefault(module, {})
        for target, line in targets:
            found = resolve(target) if target.startswith("byot_ray") else None
            if found and found != module:
                edges.setdefault(found, line)
    return graph


def external_imports() -> dict[str, dict[str, int]]:
    """``{module: {imported module outside the package, as written: line}}``."""
    return {module: {name: line for name, line in reversed(targets)
                     if name.split(".")[0] != "byot_ray" and name != "__future__"}
            for module, targets in _imports().items()}


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert "byot_ray.runtime.session" in graph["byot_ray.algorithms.loop"]  # the walk sees real edges
    found = cycles(graph)
    detail = [" -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(c, c[1:] + c[:1]) if b in graph[a])
              for c in found]
    assert not found, detail


def test_the_cycle_check_finds_a_cycle_through_a_function_level_import():
    assert cycles({"a": {"b": 1}, "b": {"c": 3}, "c": {"a": 7}, "d": {"a": 2}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b": 1}, "b": {}}) == []


def _within(name: str, prefixes) -> bool:
    """``name`` is one of ``prefixes`` or inside one; a prefix ending in ``.`` only what is
    inside it (``byot_ray.algorithms.``: the algorithms, not the registry config reads)."""
    return any(name.startswith(p) if p.endswith(".") else name == p or name.startswith(p + ".") for p in prefixes)


def layer_violations(layer: str, forbidden, allowed_edges=frozenset(), graph=None, external=None) -> list[str]:
    """Every module of ``forbidden`` (package modules or outside ones: ``ray``, ``torch``)
    that a module of ``layer`` reaches through the package's imports, as the import chain
    that reaches it; ``allowed_edges`` (``(importer, imported)``) are not followed."""
    graph = import_graph() if graph is None else graph
    external = external_imports() if external is None else external
    out = []
    for start in sorted(m for m in graph if _within(m, [layer])):
        parent, todo = {start: None}, [start]
        while todo:
            m = todo.pop()
            for w in sorted(graph.get(m, {})):
                if w not in parent and (m, w) not in allowed_edges:
                    parent[w] = m
                    todo.append(w)
        for m in sorted(parent):
            hits = [m] if _within(m, forbidden) else []
            hits += [f"{m} imports {x} (line {line})" for x, line in external.get(m, {}).items()
                     if _within(x, forbidden)]
            chain = []
            v = parent[m]
            while v is not None:
                chain.append(v)
                v = parent[v]
            via = f" (via {' <- '.join(chain)})" if chain else ""
            out += [f"{h}{via}" for h in hits]
    return sorted(set(out))


#: the ``rllib:`` teacher source: ``teachers.load_teacher`` imports RLlib's module loader
#: inside the function, only for such a source (RLlib is optional; the module imports
#: ``ray.rllib``, never Ray's runtime, checked below)
RLLIB_TEACHER = ("byot_ray.learning.teachers", "byot_ray.rllib.teacher")

#: layer: what it must never reach (above it, or a dependency it must not need). Every layer
#: reaches ``byot_ray.algorithms`` itself, the registry of import paths that config reads.
_BOTTOM = ("byot_ray.envs", "byot_ray.learning", "byot_ray.reporting", "byot_ray.runtime", "byot_ray.rllib",
           "byot_ray.algorithms.", "ray", "torch")
LAYERS = {
    **{m: _BOTTOM for m in ("byot_ray.config", "byot_ray.seeding", "byot_ray.files", "byot_ray.hostinfo",
                            "byot_ray.redaction")},
    "byot_ray.envs": ("byot_ray.learning", "byot_ray.reporting", "byot_ray.runtime", "byot_ray.algorithms.",
                      "byot_ray.rllib", "ray"),
    "byot_ray.learning": ("byot_ray.runtime", "byot_ray.algorithms.", "byot_ray.reporting", "byot_ray.rllib",
                          "ray"),
    "byot_ray.reporting": ("byot_ray.runtime", "byot_ray.algorithms.", "byot_ray.learning", "byot_ray.rllib",
                           "ray", "torch"),
    # the one row schema of the wire and the datasets: numpy and pyarrow, nothing of ours above it
    "byot_ray.batches": ("byot_ray.learning", "byot_ray.reporting", "byot_ray.runtime", "byot_ray.algorithms.",
                         "byot_ray.rllib", "byot_ray.dataset", "byot_ray.envs", "ray", "torch"),
}


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_a_layer_reaches_nothing_above_it(layer):
    found = layer_violations(layer, LAYERS[layer], allowed_edges={RLLIB_TEACHER})
    assert not found, found


def test_the_learning_layer_imports_no_runtime_algorithms_or_ray():
    graph = import_graph()
    assert "byot_ray.learning.models" in graph["byot_ray.learning.ppo"]  # the walk sees real edges
    assert RLLIB_TEACHER[1] in graph[RLLIB_TEACHER[0]]  # the one edge not followed is real
    forbidden = ("byot_ray.runtime", "byot_ray.algorithms.", "ray")  # algorithms.: config reads the registry
    assert not layer_violations("byot_ray.learning", forbidden, allowed_edges={RLLIB_TEACHER})
    # the rllib: teacher source reaches RLlib only: no runtime, no algorithm, no Ray outside ray.rllib
    reached = layer_violations(RLLIB_TEACHER[1], forbidden)
    assert reached and all(" imports ray.rllib" in r for r in reached), reached


def test_the_layer_check_finds_an_upward_import():
    # a real one (a runtime module reaches Ray), one two imports away, and none past an allowed edge
    assert any(" imports ray" in v for v in layer_violations("byot_ray.runtime.placement", ("ray",)))
    graph = {"a.low": {"a.mid": 1}, "a.mid": {"a.high": 2}, "a.high": {}}
    assert layer_violations("a.low", ("a.high",), graph=graph, external={}) == ["a.high (via a.mid <- a.low)"]
    assert layer_violations("a.low", ("a.high",), allowed_edges={("a.mid", "a.high")}, graph=graph,
                            external={}) == []
    assert layer_violations("a.low", ("ray",), graph=graph, external={"a.mid": {"ray.data": 9}}) == [
        "a.mid imports ray.data (line 9) (via a.low)"]
