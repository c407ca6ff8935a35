"""The package structure: who may import whom.

Processes meet only on LCM (and CAN, and MAVLink), so a process package never imports
another process package; `common` and `lcmtypes` sit below them all; tools and benchmarks
sit above. Every import counts, including those inside functions, so the rule cannot be
hidden by a lazy import.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("lcmtypes", "common", "sim_bridge", "robot_driver", "mocap_bridge", "planner",
            "executor", "tools", "benchmarks")

# What each package may import from the project (besides itself).
ALLOWED = {
    "lcmtypes": set(),
    "common": {"lcmtypes"},
    "sim_bridge": {"common", "lcmtypes"},
    "robot_driver": {"common", "lcmtypes"},
    "mocap_bridge": {"common", "lcmtypes"},
    "planner": {"common", "lcmtypes"},
    "executor": {"common", "lcmtypes"},
    "tools": {"common", "lcmtypes", "sim_bridge", "robot_driver", "mocap_bridge", "planner",
              "executor"},
    "benchmarks": {"common", "lcmtypes", "sim_bridge", "robot_driver", "mocap_bridge", "planner",
                   "executor", "tools"},
}


def project_imports(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, top-level project package) of every import in a module, at any depth."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:                       # relative: within the same package
                names = [package]
            else:
                names = [node.module or ""]
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
              and getattr(node.func, "attr", getattr(node.func, "id", "")) in ("import_module", "__import__")
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            names = [node.args[0].value]
        else:
            continue
        for n in names:
            top = n.split(".")[0]
            if top in PACKAGES:
                out.append((node.lineno, top))
    return out


def import_graph() -> dict[str, dict[str, list[str]]]:
    """package -> imported package -> ['file:line', ...]."""
    graph: dict[str, dict[str, list[str]]] = {p: {} for p in PACKAGES}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            for line, top in project_imports(path, pkg):
                if top != pkg:
                    graph[pkg].setdefault(top, []).append(f"{path.relative_to(REPO)}:{line}")
    return graph


def test_the_walker_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\n\ndef f():\n    from executor.core import ExecutorCore\n"
                 "    import sim_bridge.core as sc\n    importlib.import_module('planner.transfer')\n")
    assert sorted(t for _, t in project_imports(f, "tools")) == ["executor", "planner", "sim_bridge"]


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_it_may(package):
    graph = import_graph()
    bad = {dep: where for dep, where in graph[package].items() if dep not in ALLOWED[package]}
    assert not bad, f"{package} imports {sorted(bad)} ({bad}); it may import only {sorted(ALLOWED[package])}"


def test_no_package_cycle():
    graph = {p: set(deps) for p, deps in import_graph().items()}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(p, path):
        state[p] = 1
        for q in sorted(graph[p]):
            if state.get(q) == 1:
                cycle.extend(path[path.index(q):] + [q] if q in path else [p, q])
                return True
            if state.get(q) is None and visit(q, path + [q]):
                return True
        state[p] = 2
        return False

    for p in PACKAGES:
        if state.get(p) is None and visit(p, [p]):
            break
    assert not cycle, f"package cycle: {' -> '.join(cycle)}"


def test_tests_do_not_need_process_internals_for_scaffolding():
    """Test scaffolding (spawning processes, recording channels) lives in tests/ or tools/,
    not inside a process package."""
    for pkg in ("executor", "robot_driver", "sim_bridge", "mocap_bridge", "planner"):
        assert not (REPO / pkg / "harness.py").exists(), f"{pkg}/harness.py: move it to tools/ or tests/"


# Underscore names that are public by their library's convention.
PUBLIC_UNDERSCORE = {"_exit",                                    # os._exit
                     "_replace", "_asdict", "_fields", "_make"}  # namedtuple's API


def private_accesses(path: Path) -> list[str]:
    """'file:line: expr' for every `obj._name` where obj is not self/cls and `_name` is not
    defined in the same file (a class reaching into another object, or a module's privates)."""
    tree = ast.parse(path.read_text(), str(path))
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) \
                and isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
            own.add(node.attr)
    out = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            continue
        if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
            continue
        if node.attr in own or node.attr in PUBLIC_UNDERSCORE:
            continue
        name = path.relative_to(REPO) if path.is_relative_to(REPO) else path.name
        out.append(f"{name}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_the_private_access_walker_sees_one(tmp_path):
    f = tmp_path / "probe.py"
    f.write_text("class A:\n    def __init__(self):\n        self._mine = 1\n\n    def same(self, other):\n"
                 "        return other._mine\n\n\ndef f(bus):\n    return bus._socket, bus.fileno()\n")
    assert private_accesses(f) == ["probe.py:10: bus._socket"]


def test_no_access_to_private_attributes_of_other_objects():
    """Public seams only: python-can's fileno() and message API, lcm-gen's encode(), methods
    on the objects that own the state. Tests too go through public names."""
    found = []
    for pkg in PACKAGES + ("tests",):
        for path in sorted((REPO / pkg).rglob("*.py")):
            if pkg == "lcmtypes":
                continue                          # lcm-gen's output uses its own privates
            found += private_accesses(path)
    assert not found, "private attributes of other objects:\n" + "\n".join(found)
