"""``config/estimator.yaml`` and the README's parameter table, generated from the settings dataclasses.

Both are written from the field metadata of :class:`~irld_ros.core.config.EstimatorConfig`
and :class:`~irld_ros.node.settings.NodeSettings`, so a changed default or help text
reaches the documentation by ``python -m irld_ros.node.param_docs --write``; a test
fails while either file is out of date.  This module does not import rclpy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from .settings import CONFIG_NAMES, SETTING_NAMES, parameter_info

YAML_HEADER = """\
# Defaults of the estimator node (irld_ros/ros/estimator_node.py), generated from
# EstimatorConfig (irld_ros/core/config.py) and NodeSettings (irld_ros/node/settings.py).
# Load with: irld-ros estimator --ros-args --params-file config/estimator.yaml
# Meaning, units and ranges of every parameter: docs/node.md.
"""

TABLE_HEADER = "| parameter | type | default | range / choices | meaning |\n|---|---|---|---|---|\n"


def all_settings() -> list[tuple[str, dict[str, Any]]]:
    """(name, metadata with default) of every node parameter: estimator settings first."""
    return [(name, parameter_info(name)) for name in CONFIG_NAMES + SETTING_NAMES]


def yaml_value(value: Any) -> str:
    """A default as YAML: strings double-quoted, the rest as PyYAML writes them."""
    if isinstance(value, str):
        return json.dumps(value)
    return str(yaml.safe_dump(value)).split("\n")[0]


def params_yaml() -> str:
    """The text of ``config/estimator.yaml``."""
    lines = [YAML_HEADER + "estimator:", "  ros__parameters:", "    # --- estimator (same settings as the offline CLI)"]
    for name, info in all_settings():
        if name == SETTING_NAMES[0]:
            lines.append("    # --- node")
        note = " (read-only)" if info.get("read_only") else ""
        lines.append(f"    {name}: {yaml_value(info['default'])}  # {info['help']}{note}")
    return "\n".join(lines) + "\n"


def ros_type(default: Any) -> str:
    """The ROS parameter type of a default value."""
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "double"
    return "string"


def value_range(info: dict[str, Any]) -> str:
    """``[lo, hi]`` / ``(lo, hi)`` / choices, as in the table."""
    if info.get("choices"):
        return " \\| ".join(info["choices"])
    if isinstance(info["default"], (bool, str)):
        return ""
    lo, hi = info.get("lo"), info.get("hi")
    left = "(" if info.get("open_lo") else "["
    right = ")" if info.get("open_hi") else "]"
    return f"{left}{'-∞' if lo is None else f'{lo:g}'}, {'∞' if hi is None else f'{hi:g}'}{right}"


def table_default(default: Any) -> str:
    """A default as the table shows it."""
    if isinstance(default, bool):
        return "true" if default else "false"
    if isinstance(default, str):
        return json.dumps(default)
    return repr(default)


def params_table() -> str:
    """The README's parameter table (markdown)."""
    rows = []
    for name, info in all_settings():
        meaning = info["help"] + (f" [{info['unit']}]" if info.get("unit") else "") + "."
        if info.get("read_only"):
            meaning += " **read-only** (restart to change)."
        rows.append(f"| `{name}` | {ros_type(info['default'])} | `{table_default(info['default'])}` | {value_range(info)} | {meaning} |")
    return TABLE_HEADER + "\n".join(rows) + "\n"


def replace_table(readme: str, table: str) -> str:
    """``readme`` with its parameter table (from TABLE_HEADER to the first blank line) replaced."""
    start = readme.index(TABLE_HEADER)
    end = readme.index("\n\n", start)
    return readme[:start] + table.rstrip("\n") + readme[end:]


def main(argv: list[str] | None = None) -> int:
    """Print, check or rewrite config/estimator.yaml and the README table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--root", type=Path, default=Path("."), help="repository root (default: .)")
    parser.add_argument("--write", action="store_true", help="rewrite config/estimator.yaml and the README's table")
    args = parser.parse_args(argv)
    yaml_path, readme_path = args.root / "config" / "estimator.yaml", args.root / "README.md"
    new_readme = replace_table(readme_path.read_text(), params_table())
    if args.write:
        yaml_path.write_text(params_yaml())
        readme_path.write_text(new_readme)
        print(f"wrote {yaml_path} and the parameter table of {readme_path}")
        return 0
    stale = [str(p) for p, new in ((yaml_path, params_yaml()), (readme_path, new_readme)) if p.read_text() != new]
    if stale:
        print(f"out of date: {', '.join(stale)}; run python -m irld_ros.node.param_docs --write", file=sys.stderr)
        return 1
    print("config/estimator.yaml and the README's parameter table are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
