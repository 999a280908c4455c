"""Imports flow one way: qp and robots at the bottom, neuro_solver on qp only, then
mpc <- sim <- experiments. Checked two ways: statically over every import statement (function
bodies included), and by importing the solver packages in a fresh interpreter with the packages
above them blocked."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("compiled", "qp", "robots", "neuro_solver", "mpc", "sim", "experiments")
ALLOWED: dict[str, set[str]] = {
    "compiled": set(),
    "qp": {"compiled"},
    "robots": set(),
    "neuro_solver": {"compiled", "qp"},
    "mpc": {"compiled", "qp", "robots"},
    "sim": {"compiled", "qp", "robots", "mpc"},
    "experiments": {"compiled", "qp", "robots", "neuro_solver", "mpc", "sim"},
}


def _imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_imports_a_package_above_it(package):
    offenders = []
    for path in sorted((REPO / package).rglob("*.py")):
        bad = _imported_packages(path) - ALLOWED[package] - {package}
        if bad:
            offenders.append(f"{path.relative_to(REPO)} imports {sorted(bad)}")
    assert not offenders, offenders


@pytest.mark.parametrize("package, blocked", [
    ("neuro_solver", ("mpc", "sim", "experiments", "robots")),
    ("qp", ("mpc", "sim", "experiments", "robots", "neuro_solver")),
    ("compiled", ("qp", "mpc", "sim", "experiments", "robots", "neuro_solver")),
])
def test_solver_packages_import_with_the_application_blocked(package, blocked):
    """`import neuro_solver` (and every submodule, subpackages' too) works with mpc and the rest
    made unimportable."""
    modules = [package] + [m.name for m in pkgutil.walk_packages([str(REPO / package)],
                                                                 prefix=f"{package}.")]
    code = "\n".join([
        "import sys",
        *[f"sys.modules[{name!r}] = None" for name in blocked],
        "import importlib",
        *[f"importlib.import_module({m!r})" for m in modules],
        "print('ok')",
    ])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_the_registry_finds_the_emulator_without_naming_it():
    """qp's registry lists the emulator through the distribution's entry points."""
    from qp.registry import BUILTIN_SOLVERS, registered_solvers

    assert "neuro" not in BUILTIN_SOLVERS
    assert registered_solvers()["neuro"] == "neuro_solver.adapter:NeuroSolver"
    assert "neuro_solver" not in (REPO / "qp" / "registry.py").read_text().split('"""', 2)[2]


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_level_imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules `path` imports outside function bodies (what runs when it is
    imported), `if TYPE_CHECKING:` blocks included: `from a.b import c` counts as a.b.c when that
    is a module, else as a.b."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in modules else node.module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), filename=str(path)))
    return found & modules


def test_no_import_cycle_among_the_modules():
    """No module imports itself back through others (TYPE_CHECKING imports count: a type that
    needs the importer's own module means the two belong elsewhere)."""
    paths = [p for package in PACKAGES for p in sorted((REPO / package).rglob("*.py"))]
    modules = {_module_name(p) for p in paths}
    graph = {_module_name(p): _module_level_imports(p, modules) - {_module_name(p)} for p in paths}
    cycles, state = [], {}

    def walk(module: str, stack: list[str]) -> None:
        state[module] = "open"
        for target in sorted(graph[module]):
            if state.get(target) == "open":
                cycles.append(" -> ".join(stack[stack.index(target):] + [target]))
            elif target not in state:
                walk(target, [*stack, target])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            walk(module, [module])
    assert not cycles, cycles


def _imports_numba(path: Path) -> bool:
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "numba" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "numba":
            return True
    return False


NUMBA_ALLOWED = {"compiled/__init__.py", "compiled/rules.py", "sim/mujoco_c.py"}


@pytest.mark.parametrize("package", ["qp", "robots", "sim", "experiments", "mpc", "neuro_solver"])
def test_only_the_compile_convention_imports_numba(package):
    """A compiled loop is written with `compiled.loop` (numba behind it, signatures declared);
    only that package and MuJoCo's C declarations for numba (`sim.mujoco_c`) import numba."""
    offenders = [str(p.relative_to(REPO)) for p in sorted((REPO / package).rglob("*.py"))
                 if str(p.relative_to(REPO)) not in NUMBA_ALLOWED and _imports_numba(p)]
    assert not offenders, offenders


def _compiled_functions(tree: ast.AST) -> list[str]:
    """Functions decorated with `compiled.loop(...)` (imported as `loop` or used as
    `compiled.loop`)."""
    names = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
             and node.module == "compiled" for a in node.names if a.name == "loop"}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for dec in node.decorator_list:
                func = dec.func if isinstance(dec, ast.Call) else dec
                if (isinstance(func, ast.Name) and func.id in names) or (
                        isinstance(func, ast.Attribute) and func.attr == "loop"
                        and isinstance(func.value, ast.Name) and func.value.id == "compiled"):
                    found.append(node.name)
    return found


def test_compiled_loops_live_in_loops_modules():
    """Every function compiled with `compiled.loop` is in a module named `*_loops.py` (or the
    shared rules), so a newcomer finds compiled code by its file name."""
    offenders, seen = [], 0
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            rel = str(path.relative_to(REPO))
            found = _compiled_functions(ast.parse(path.read_text(), filename=rel))
            seen += len(found)
            if found and not (rel == "compiled/rules.py" or path.name.endswith("_loops.py")):
                offenders += [f"{rel}:{name}" for name in found]
    assert not offenders, offenders
    assert seen > 10  # the check finds the project's loops at all


def test_the_test_run_compiles_every_loop_module_up_front():
    """tests/conftest.py splits the cold compile over two processes; a loop module missing from
    its lists compiles alone in the main process at its first import (~5-20 s each)."""
    from tests import conftest

    listed = set(conftest._LOOPS_IN_SECOND_PROCESS) | set(conftest._LOOPS_HERE)
    found = {".".join(path.relative_to(REPO).with_suffix("").parts)
             for package in ("compiled", "experiments", "mpc", "neuro_solver", "qp", "robots", "sim")
             for path in (REPO / package).rglob("*_loops.py")}
    assert found == listed
