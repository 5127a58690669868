"""The package's structure: layers import only downwards, no import cycle, modules and classes of a readable size.

Every module is found by walking ``irld_ros/``, so a new module is covered without
editing this file.  Imports are read with ``ast`` from the whole tree of each module:
module level, inside functions and methods, and under ``if TYPE_CHECKING:``, so an import
moved into a function to dodge a cycle or a layer is still seen.  Only imports of
irld_ros modules count for cycles; what a layer may import of ROS is checked anywhere in
it (a lazy import of torch or matplotlib is no concern of these tests).  The rclpy-free
layers are also imported in a fresh interpreter to catch what they pull in through
third-party packages.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "irld_ros"

ROS_PACKAGES = (
    "rclpy",
    "rosidl_runtime_py",
    "rosidl_parser",
    "rosbag2_py",
    "launch",
    "launch_ros",
    "ament_index_python",
    "builtin_interfaces",
    "std_msgs",
    "std_srvs",
    "geometry_msgs",
    "nav_msgs",
    "diagnostic_msgs",
    "lifecycle_msgs",
    "rcl_interfaces",
)
"""Top-level names of ROS 2 Python packages: core imports none of them."""

RCLPY_FREE_MAY_USE = ("ament_index_python",)
"""What bags/, node/ and interfaces.py may use of ROS 2: the ament index (a lookup of
installed message definition files), no rclpy, no runtime, no message classes."""

MAX_NODE_MODULE_LINES = 400
MAX_CLASS_LINES = 250


# ------------------------------------------------------------------ reading the package


def module_name(path: Path) -> str:
    """``irld_ros/core/planning.py`` -> ``irld_ros.core.planning``; a package's ``__init__`` -> the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(under: str = "") -> dict[str, Path]:
    """Module name -> file of every module of irld_ros (under ``irld_ros/<under>`` if given)."""
    base = PACKAGE / under if under else PACKAGE
    files = [base] if base.suffix == ".py" else sorted(base.rglob("*.py"))
    return {module_name(f): f for f in files if "__pycache__" not in f.parts}


ALL = modules()


def resolve(importer: str, is_package: bool, level: int, module: str | None) -> str:
    """The absolute name of ``from <level dots><module> import ...`` written in ``importer``."""
    if level == 0:
        return module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def source_imports(source: str, name: str, *, is_package: bool = False) -> list[tuple[str, int]]:
    """(imported module, line) of every import statement anywhere in ``source``, the text of
    module ``name``: module level, in functions and classes, under ``if TYPE_CHECKING:``.

    ``from X import y`` names ``X.y`` when that is a module of irld_ros, else ``X``.
    """
    found: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = resolve(name, is_package, node.level, node.module)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append((sub if sub in ALL else base, node.lineno))
    return sorted(set(found), key=lambda item: (item[1], item[0]))


def imports(name: str) -> list[tuple[str, int]]:
    """(imported module, line) of every import in module ``name`` (:func:`source_imports`)."""
    path = ALL[name]
    return source_imports(path.read_text(), name, is_package=path.name == "__init__.py")


def top_level(imported: str) -> str:
    return imported.split(".")[0]


# ------------------------------------------------------------------ (a) layers


def test_every_layer_is_found():
    for layer in ("core", "bags", "node", "ros", "commands", "experiments"):
        assert modules(layer), f"irld_ros/{layer}/ has no modules"
    assert len(modules("core")) > 10


@pytest.mark.parametrize("name", sorted(modules("core")))
def test_core_imports_nothing_above_it_and_no_ros(name):
    bad = [
        f"{ALL[name].relative_to(ROOT)}:{line} imports {imported}"
        for imported, line in imports(name)
        if (top_level(imported) == "irld_ros" and not imported.startswith("irld_ros.core")) or top_level(imported) in ROS_PACKAGES
    ]
    assert not bad, "\n".join(bad)


RCLPY_FREE = sorted(set(modules("core")) | set(modules("bags")) | set(modules("node")) | set(modules("interfaces.py")))


@pytest.mark.parametrize("name", RCLPY_FREE)
def test_rclpy_free_layers_never_import_ros(name):
    bad = [
        f"{ALL[name].relative_to(ROOT)}:{line} imports {imported}"
        for imported, line in imports(name)
        if (top_level(imported) in ROS_PACKAGES and top_level(imported) not in RCLPY_FREE_MAY_USE)
        or imported.startswith(("irld_ros.ros", "irld_ros.commands", "irld_ros.cli"))
    ]
    assert not bad, "\n".join(bad)


def test_importing_every_rclpy_free_module_loads_no_ros_and_core_loads_nothing_above_it():
    """In a fresh interpreter: what the imports pull in, third-party packages included."""
    code = (
        "import importlib, json, sys\n"
        f"for name in {sorted(modules('core'))!r}: importlib.import_module(name)\n"
        "core = sorted(m for m in sys.modules if m.startswith('irld_ros.') and not m.startswith('irld_ros.core'))\n"
        f"for name in {RCLPY_FREE!r}: importlib.import_module(name)\n"
        f"ros = sorted(m for m in sys.modules if m.split('.')[0] in {ROS_PACKAGES!r})\n"
        "print(json.dumps({'above_core': core, 'ros': ros}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded = __import__("json").loads(proc.stdout.strip().splitlines()[-1])
    assert loaded["above_core"] == [], f"importing irld_ros.core loads {loaded['above_core']}"
    assert loaded["ros"] == [], f"importing core, bags, node and interfaces loads {loaded['ros']}"


# ------------------------------------------------------------------ (b) no import cycle


def packages_run(importer: str, imported: str) -> set[str]:
    """The irld_ros packages whose ``__init__`` importing ``imported`` from ``importer`` runs first:
    those above ``imported`` that are not above ``importer`` (its own are loaded already)."""
    own = {importer.rsplit(".", i)[0] for i in range(importer.count(".") + 1)}
    above = {imported.rsplit(".", i)[0] for i in range(1, imported.count(".") + 1)}
    return {p for p in above - own if p in ALL}


def import_graph() -> dict[str, set[str]]:
    """Module -> the irld_ros modules it imports anywhere (module level, in a function, under
    ``TYPE_CHECKING``), and the packages whose ``__init__`` those imports run."""
    graph: dict[str, set[str]] = {}
    for name in ALL:
        edges: set[str] = set()
        for imported, _ in imports(name):
            if imported in ALL:
                edges |= {imported} | packages_run(name, imported)
        graph[name] = edges - {name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


def test_imports_are_read_in_functions_and_type_checking_blocks():
    source = (
        "import numpy\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from .gridworld import TileMap\n"
        "def f():\n"
        "    import torch\n"
        "    from .maps import building\n"
        "class C:\n"
        "    def g(self):\n"
        "        from . import config\n"
    )
    assert source_imports(source, "irld_ros.core.demos") == [
        ("numpy", 1),
        ("typing", 2),
        ("irld_ros.core.gridworld", 4),
        ("torch", 6),
        ("irld_ros.core.maps.building", 7),
        ("irld_ros.core.config", 10),
    ]


def test_an_import_runs_the_init_of_every_package_above_the_module_but_the_importers_own():
    assert packages_run("irld_ros.core.config", "irld_ros.core.estimators.neural.names") == {
        "irld_ros.core.estimators",
        "irld_ros.core.estimators.neural",
    }
    assert packages_run("irld_ros.core.estimators.mle", "irld_ros.core.estimators.base") == set()
    assert packages_run("irld_ros.ros.runtime", "irld_ros.core.gridworld") == {"irld_ros.core"}


def test_find_cycle_reports_a_cycle_and_accepts_a_tree():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_among_irld_ros_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


# ------------------------------------------------------------------ (c) sizes


def test_node_and_ros_modules_are_at_most_400_lines():
    long = {
        str(path.relative_to(ROOT)): n
        for path in [*modules("node").values(), *modules("ros").values()]
        if (n := len(path.read_text().splitlines())) > MAX_NODE_MODULE_LINES
    }
    assert not long, f"modules over {MAX_NODE_MODULE_LINES} lines: {long}"


def test_no_class_is_over_250_lines():
    long = {}
    for path in ALL.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and (n := node.end_lineno - node.lineno + 1) > MAX_CLASS_LINES:
                long[f"{path.relative_to(ROOT)}::{node.name}"] = n
    assert not long, f"classes over {MAX_CLASS_LINES} lines: {long}"


def test_test_modules_have_unique_names():
    """pytest imports test modules by basename (no packages under test/): two with one name cannot both be collected."""
    from collections import Counter

    names = Counter(p.name for p in (ROOT / "test").rglob("test_*.py"))
    assert not [n for n, k in names.items() if k > 1], "test modules with the same name: " + ", ".join(n for n, k in names.items() if k > 1)
