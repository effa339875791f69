"""The benchmark scripts stand on the library: none imports another, and every one says its
machine and writes its JSON through the same helpers (byot_ray.hostinfo, byot_ray.files)."""

import ast
import json
from pathlib import Path

from byot_ray import hostinfo
from byot_ray.files import write_json

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py"))


def _imported_modules(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_no_benchmark_imports_another():
    stems = {p.stem for p in SCRIPTS}
    for path in SCRIPTS:
        mods = _imported_modules(path)
        others = sorted(m for m in mods if m.split(".")[0] == "benchmarks" or m in stems)
        assert not others, f"{path.name} imports {others}: move the shared part into byot_ray"
        assert "spec_from_file_location" not in path.read_text(), f"{path.name} loads another script"


def test_machine_info_names_the_cpu_cores_python_and_packages():
    info = hostinfo.machine_info(("numpy", "no-such-package"))
    assert set(info) == {"cpu", "cpu_id", "cores", "python", "numpy", "no-such-package"}
    assert info["cpu"] == hostinfo.cpu_model() and info["no-such-package"] is None
    import numpy

    assert info["numpy"] == numpy.__version__
    assert hostinfo.machine_summary() == f"{info['cpu']}, {info['cores']} cores ({info['cpu_id']})"


def test_write_json_writes_whole_files_and_makes_the_folder(tmp_path):
    path = tmp_path / "a" / "b.json"
    write_json(path, {"b": 1, "a": [1.5, None]}, indent=1, sort_keys=True)
    text = path.read_text()
    assert text.endswith("}\n") and json.loads(text) == {"a": [1.5, None], "b": 1}
    assert text.index('"a"') < text.index('"b"')
    write_json(path, {"c": 2}, indent=2)  # replaced whole
    assert path.read_text() == json.dumps({"c": 2}, indent=2) + "\n"
    assert [p.name for p in path.parent.iterdir()] == ["b.json"]  # no temporary file left
