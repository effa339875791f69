"""The package's layers: reading a config imports no Ray, and no module imports, directly or
through others, a module that imports it back (module-level and function-level imports)."""

from __future__ import annotations

import ast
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


def import_graph() -> dict[str, dict[str, int]]:
    """``{module: {imported module of the package: line}}``, every import statement of
    the package counted wherever it stands (module top, function, class)."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}

    def resolve(name: str) -> str | None:
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for module, path in paths.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        edges = graph.setdefault(module, {})
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                found = resolve(target) if target.startswith("byot_ray") else None
                if found and found != module:
                    edges.setdefault(found, node.lineno)
    return graph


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
