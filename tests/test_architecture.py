"""The package's layers point one way, with no import cycle, and FiPy stays where it belongs.

Every import of a fipy_seg module counts, at module level or inside a function. The layers
are those of docs/architecture.md; a module may import from its own layer or from layers
below it, never above, and the imports form no cycle.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fipy_seg"

LAYERS = ["base", "physics", "linalg", "schemes", "stepping", "results", "backends",
          "geometries", "dem", "apps"]
"""The subpackages in import order (docs/architecture.md): each is a layer."""

NUMPY_ONLY = ["base.checks", "base.versions", "base.paper", "base.atomic",
              "physics.percolation", "physics.sizes", "physics.kinematics", "physics.mixture",
              "physics.species", "physics.closures",
              "linalg.newton", "linalg.sparse", "linalg.tridiagonal", "schemes.pairflux",
              "schemes.flowing_layer",
              "schemes.chute_cells", "schemes.grading", "stepping.settings", "stepping.engines",
              "stepping.trackers",
              "stepping.trbdf2",
              "results.grid", "results.result", "results.storage", "results.vtu",
              "results.pvd", "results.figures", "results.vtkview", "geometries.chute",
              "geometries.fed_layer", "geometries.heap", "geometries.cone", "dem.deck",
              "dem.engine", "dem.frames", "apps.cases", "apps.cli", "apps.sweep",
              "apps.casekit"]


def modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        if parts:
            out[".".join(parts)] = path
    return out


def layer_of(name: str) -> int:
    top = name.split(".")[0]
    if top in LAYERS:
        return LAYERS.index(top)
    raise AssertionError(f"module fipy_seg.{name} is in no layer; add it to LAYERS and to "
                         "docs/architecture.md")


def imports(path: Path, known: set[str]) -> set[str]:
    """fipy_seg modules imported anywhere in a file (function bodies included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("fipy_seg"):
            base = node.module.removeprefix("fipy_seg").lstrip(".")
            names = [f"{base}.{a.name}".lstrip(".") for a in node.names] + [base]
        elif isinstance(node, ast.Import):
            names = [a.name.removeprefix("fipy_seg").lstrip(".") for a in node.names
                     if a.name.startswith("fipy_seg")]
        for name in names:
            # `from fipy_seg import heap` names a module; `from fipy_seg.x import f` names x
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                found.add(name)
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(path, known) - {name} for name, path in mods.items() if name}


def test_every_module_lives_in_a_layer_folder():
    """No module beside the layers: each is fipy_seg/<layer>/..., and every layer folder is a
    package whose docstring says what it holds."""
    loose = [p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py"]
    assert not loose, f"modules outside the layer folders: {loose}"
    folders = sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__")
    assert folders == sorted(LAYERS)
    for layer in LAYERS:
        doc = ast.get_docstring(ast.parse((PACKAGE / layer / "__init__.py").read_text()))
        assert doc and len(doc) > 40, f"fipy_seg/{layer}/__init__.py needs a docstring"


def bare_package_imports(root: Path) -> list[str]:
    """Places in the package that import ``fipy_seg`` itself (``import fipy_seg`` or ``from
    fipy_seg import x``): each runs the package's __init__, which imports the geometries, so
    a lower layer doing it reaches up."""
    found = []
    for path in root.rglob("*.py"):
        if path == root / "__init__.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Import) and any(a.name == "fipy_seg" for a in node.names)
                    or isinstance(node, ast.ImportFrom) and node.module == "fipy_seg"):
                found.append(f"{path.relative_to(root)}:{node.lineno}")
    return found


def test_no_module_imports_the_package_itself():
    assert bare_package_imports(PACKAGE) == []


def test_the_bare_import_count_finds_one(tmp_path):
    """The count above can fail: both forms are found."""
    (tmp_path / "__init__.py").write_text("")
    (tmp_path / "a.py").write_text("import fipy_seg\n")
    (tmp_path / "b.py").write_text("def f():\n    from fipy_seg import heap\n")
    assert sorted(bare_package_imports(tmp_path)) == ["a.py:1", "b.py:2"]


def test_every_import_points_down_the_layers():
    wrong = []
    for name, deps in graph().items():
        for dep in deps:
            if layer_of(dep) > layer_of(name):
                wrong.append(f"{name} ({LAYERS[layer_of(name)]}) imports {dep} "
                             f"({LAYERS[layer_of(dep)]})")
    assert not wrong, "\n".join(sorted(wrong))


def test_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(g.get(node, ())):
            if state.get(dep) == 1:
                cycle = stack[stack.index(dep):] + [dep]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if dep not in state:
                visit(dep)
        stack.pop()
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node)


def test_the_cycle_check_finds_a_cycle(tmp_path, monkeypatch):
    """The check above can fail: a two-module cycle is reported."""
    pkg = tmp_path / "fipy_seg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from fipy_seg import b\n")
    (pkg / "b.py").write_text("from fipy_seg.a import f\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", pkg)
    monkeypatch.setattr(sys.modules[__name__], "LAYERS", ["a", "b"])
    with pytest.raises(AssertionError, match="import cycle"):
        test_no_import_cycle()


def test_numpy_paths_import_no_fipy():
    """Importing every numpy-only module, and running the numpy solvers, leaves FiPy out."""
    names = ", ".join(f"fipy_seg.{m}" for m in NUMPY_ONLY)
    code = (f"import sys, warnings; warnings.simplefilter('ignore'); import {names}\n"
            "from fipy_seg.geometries import chute, heap\n"
            "chute.solve_steady([1, 2], [0.5, 0.5], Gamma=10.0, cells=16)\n"
            "chute.solve_periodic([1, 2], [0.5, 0.5], Gamma=10.0, cells=16, t_end=0.01, "
            "steady_tol=None)\n"
            "heap.solve_transient([1e-3, 2e-3], [0.5, 0.5], L=0.4, delta=0.01, q=5e-4, "
            "D=1.4e-6, t_end=0.05, nx=8, nz=4)\n"
            "assert 'fipy' not in sys.modules, 'FiPy was imported'\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def test_fipy_internals_are_read_only_in_fipy_compat():
    offenders = []
    for name, path in modules().items():
        if name == "backends.fipy.compat":
            continue
        text = path.read_text()
        for attr in ("._faceAreas", "._globalOverlappingCellIDs", "._localNonOverlappingCellIDs",
                     "._orderedCellVertexIDs"):
            if attr in text:
                offenders.append(f"{name}: {attr}")
    assert not offenders, offenders


def test_no_module_shadows_the_standard_library():
    stdlib = set(sys.stdlib_module_names)
    assert not [n for n in modules() if n.split(".")[-1] in stdlib]
