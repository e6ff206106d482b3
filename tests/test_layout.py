"""The package's shape: modules of a readable size, imports that run one way (the numerical
core never imports io, render or analysis; no cycles), the Taichi-free modules free of it."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "activegran"
CORE = ("engine", "phases", "forces", "neighbours", "contact", "control", "geometry",
        "observables", "stats", "units", "backend", "config")
MAX_FILE_LINES = 480     # about 450
MAX_CLASS_LINES = 360    # about 350


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        yield (name[: -len(".__init__")] if name.endswith(".__init__") else name), path


def imports_of(name: str, path: Path) -> set[str]:
    """The package modules ``name`` imports (at any depth of its code)."""
    out = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("activegran"):
                out.add(target)
                out.update(f"{target}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("activegran"))
    return out


def test_files_and_classes_have_a_readable_size():
    too_long = []
    for name, path in modules():
        source = path.read_text()
        if len(source.splitlines()) > MAX_FILE_LINES:
            too_long.append(f"{name}: {len(source.splitlines())} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
                too_long.append(f"{name}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert too_long == []


def test_the_numerical_core_imports_neither_io_render_nor_analysis():
    for name, path in modules():
        if name.split(".")[-1] in CORE and name.count(".") == 1:
            bad = {m for m in imports_of(name, path)
                   if m.split(".")[1:2] and m.split(".")[1] in ("io", "render", "analysis")}
            assert not bad, (name, bad)


def test_module_imports_have_no_cycle():
    known = dict(modules())
    graph = {n: {m for m in imports_of(n, p) if m in known and m != n} for n, p in known.items()}
    state = {}

    def visit(n, trail):
        if state.get(n) == "done":
            return
        if state.get(n) == "active":
            pytest.fail("import cycle: " + " -> ".join(trail[trail.index(n):] + [n]))
        state[n] = "active"
        for m in sorted(graph[n]):
            if not (m.startswith(n + ".") or n.startswith(m + ".")):   # a package and its parts
                visit(m, trail + [n])
        state[n] = "done"

    for n in sorted(graph):
        visit(n, [])


@pytest.mark.parametrize("module", ["activegran.observables", "activegran.io",
                                    "activegran.analysis", "activegran.config",
                                    "activegran.stats", "activegran.units", "activegran.engine"])
def test_modules_import_without_starting_taichi(module):
    """observables, io, analysis, config: no Taichi at all; the engine imports Taichi but
    does not start it (it starts on the first Engine)."""
    code = (f"import sys, {module}\n"
            "ti = sys.modules.get('taichi')\n"
            f"assert {module!r} == 'activegran.engine' or ti is None, 'taichi imported'\n"
            "from activegran import backend\n"
            "assert backend.current_arch() is None, 'taichi started'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
