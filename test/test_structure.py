"""The package's structure: layers import only downwards, no import cycle, modules and classes of a readable size.

Every module is found by walking ``irld_ros/``, so a new module is covered without
editing this file.  Imports are read with ``ast`` (every ``import`` statement, including
those inside functions), and the rclpy-free layers are also imported in a fresh
interpreter to catch what they pull in through third-party packages.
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


def is_type_checking(node: ast.If) -> bool:
    """``if TYPE_CHECKING:`` / ``if typing.TYPE_CHECKING:``."""
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports(name: str, *, module_level: bool) -> list[tuple[str, int]]:
    """(imported module, line) of every import in module ``name``.

    ``from X import y`` names ``X.y`` when that is a module of irld_ros, else ``X``.
    ``module_level``: only the imports run when the module is imported (not inside a
    function or an ``if TYPE_CHECKING:`` block).
    """
    path = ALL[name]
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if module_level and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if module_level and isinstance(child, ast.If) and is_type_checking(child):
                visit(ast.Module(body=child.orelse, type_ignores=[]))
                continue
            if isinstance(child, ast.Import):
                found.extend((alias.name, child.lineno) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = resolve(name, is_package, child.level, child.module)
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    found.append((sub if sub in ALL else base, child.lineno))
            visit(child)

    visit(tree)
    return sorted(set(found), key=lambda item: (item[1], item[0]))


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
        for imported, line in imports(name, module_level=False)
        if (top_level(imported) == "irld_ros" and not imported.startswith("irld_ros.core")) or top_level(imported) in ROS_PACKAGES
    ]
    assert not bad, "\n".join(bad)


RCLPY_FREE = sorted(set(modules("core")) | set(modules("bags")) | set(modules("node")) | set(modules("interfaces.py")))


@pytest.mark.parametrize("name", RCLPY_FREE)
def test_rclpy_free_layers_never_import_ros(name):
    bad = [
        f"{ALL[name].relative_to(ROOT)}:{line} imports {imported}"
        for imported, line in imports(name, module_level=False)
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


def import_graph() -> dict[str, set[str]]:
    """Module -> the irld_ros modules it imports when it is imported."""
    return {name: {imported for imported, _ in imports(name, module_level=True) if imported in ALL and imported != name} for name in ALL}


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
