"""``config/estimator.yaml``, ``docs/parameters.md`` and the layout table, generated from the code.

The YAML and the parameter table are written from the field metadata of
:class:`~irld_ros.core.config.EstimatorConfig` and :class:`~irld_ros.node.settings.NodeSettings`;
the layout table of ``~/person_model``'s arrays from
:func:`irld_ros.interfaces.person_model_layout`, the layout the node publishes.  So a
changed default, help text or layout reaches the documentation by
``python -m irld_ros.node.param_docs --write``; a test fails while a file is out of date.
Generated blocks other than the parameter table sit between ``<!-- generated:NAME -->``
and ``<!-- /generated:NAME -->`` markers (in docs/interfaces.md, and in the README and
docs/node.md where they have the markers).  This module does not import rclpy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from ..interfaces import person_model_layout
from .settings import CONFIG_NAMES, SETTING_NAMES, parameter_info

NODE_KEY = "/**"
"""The params-file key of ``config/estimator.yaml``: every node name in every namespace."""

YAML_HEADER = """\
# Defaults of the estimator node (irld_ros/ros/estimator_node.py), generated from
# EstimatorConfig (irld_ros/core/config.py) and NodeSettings (irld_ros/node/settings.py)
# by python -m irld_ros.node.param_docs --write.
# Load with: ros2 run irld_ros estimator --ros-args --params-file config/estimator.yaml
# The key /** applies the values to a node of any name in any namespace
# (-r __ns:=/person1, -r __node:=tracker).  `ros2 param dump /person1/estimator` writes
# the key /person1/estimator, which loads only into a node of that exact name: change it
# to /** to load a dump into another node.
# Meaning, units, ranges and when a change applies: docs/parameters.md.
# QoS of the input readers (pose and action best effort, episode reliable): the standard
# qos_overrides.<topic>.subscription.{reliability,history,depth}, e.g.
# qos_overrides./person1/human/pose.subscription.reliability: "reliable" (docs/interfaces.md).
"""

LAYOUT = "person-model-layout"
"""Name of the generated layout block (``<!-- generated:person-model-layout -->``)."""
LAYOUT_EXAMPLE = ("land", "pit")
"""Tile types of the layout table's example (the designed map's)."""
DOC_BLOCKS = {Path("docs") / "interfaces.md": (LAYOUT,)}
"""Generated blocks a file must hold."""
OPTIONAL_BLOCKS = (Path("README.md"), Path("docs") / "node.md")
"""Files whose generated blocks are rewritten where they have the markers."""

TABLE_HEADER = "| parameter | default | range / choices | a change applies | meaning |\n|---|---|---|---|---|\n"
PARAMETERS_DOC = Path("docs") / "parameters.md"
"""The generated parameter reference (the README links to it)."""
PARAMETERS_INTRO = """\
# Parameters of the estimator node

Generated from `EstimatorConfig` (`irld_ros/core/config.py`) and `NodeSettings`
(`irld_ros/node/settings.py`) by `python -m irld_ros.node.param_docs --write`; a test
fails while this file is out of date.  Set them with `--ros-args -p <name>:=<value>`, a
params file (`config/estimator.yaml`, key `/**`) or `ros2 param set` (a double stays a
double: `ros2 param set /estimator beta 4` sets 4.0).  A bad value is refused with one
sentence; at start-up it ends the node with `estimator: error: <reason>` and exit code 2.
Read-only parameters apply at the next start.

"""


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
    lines = [YAML_HEADER + f'"{NODE_KEY}":', "  ros__parameters:", "    # --- estimator (same settings as the offline CLI)"]
    for name, info in all_settings():
        if name == SETTING_NAMES[0]:
            lines.append("    # --- node")
        note = " (read-only)" if info.get("read_only") else ""
        lines.append(f"    {name}: {yaml_value(info['default'])}  # {info['help']}{note}")
    return "\n".join(lines) + "\n"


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
    """A default as the table shows it; its form gives the ROS type (``"ed"`` string, ``5.0`` double, ``500`` int, ``true`` bool)."""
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
        applies = "**restart** (read-only)" if info.get("read_only") else info["applies"].removeprefix("at the ")
        rows.append(f"| `{name}` | `{table_default(info['default'])}` | {value_range(info)} | {applies} | {meaning} |")
    return TABLE_HEADER + "\n".join(rows) + "\n"


def layout_table(tile_names: tuple[str, ...] = LAYOUT_EXAMPLE) -> str:
    """The layout of ``~/person_model``'s arrays as a markdown table, from the code
    (:func:`~irld_ros.interfaces.person_model_layout` for ``tile_names``)."""
    rows = [f"| `{name}` | {size} | `{name}[{index}]` |" for name, size, index in person_model_layout(tile_names)]
    return (
        f"With K = {len(tile_names)} tile types ({', '.join(tile_names)}), A = 5 actions and O = 5 outcomes"
        " (up, right, down, left, stay), row-major:\n\n"
        "| field | length | element of tile type k, action a, outcome o |\n|---|---|---|\n"
        + "\n".join(rows)
        + "\n\n`probs[(k * 5 + a) * 5 + o]` = P(outcome o | tile type k, intended action a); `prob_std` its Laplace"
        " standard deviation (NaN where not computed).\n"
    )


GENERATED = {LAYOUT: layout_table}
"""Generated blocks by name."""


def markers(name: str) -> tuple[str, str]:
    """The opening and closing markers of generated block ``name``."""
    return f"<!-- generated:{name} -->", f"<!-- /generated:{name} -->"


def has_block(text: str, name: str) -> bool:
    """``text`` holds the markers of block ``name``."""
    start, end = markers(name)
    return start in text and end in text


def replace_block(text: str, name: str) -> str:
    """``text`` with the generated block ``name`` between its markers rewritten."""
    start, end = markers(name)
    a, b = text.index(start) + len(start), text.index(end)
    return text[:a] + "\n" + GENERATED[name]() + text[b:]


def regenerated(root: Path) -> dict[Path, str]:
    """Every generated file under ``root`` and its text as it should be."""
    yaml_path = root / "config" / "estimator.yaml"
    out = {yaml_path: params_yaml(), root / PARAMETERS_DOC: PARAMETERS_INTRO + params_table()}
    for rel in OPTIONAL_BLOCKS:
        path = root / rel
        text = path.read_text() if path.exists() else ""
        for name in GENERATED:
            if has_block(text, name):
                text = replace_block(text, name)
        if text:
            out[path] = text
    for rel, names in DOC_BLOCKS.items():
        path = root / rel
        if path.exists():
            text = path.read_text()
            for name in names:
                if not has_block(text, name):
                    raise SystemExit(f"{path} has no {markers(name)[0]} ... {markers(name)[1]} block")
                text = replace_block(text, name)
            out[path] = text
    return out


def main(argv: list[str] | None = None) -> int:
    """Print, check or rewrite config/estimator.yaml, docs/parameters.md and the generated blocks."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--root", type=Path, default=Path("."), help="repository root (default: .)")
    parser.add_argument("--write", action="store_true", help="rewrite config/estimator.yaml, docs/parameters.md and the docs blocks")
    args = parser.parse_args(argv)
    files = regenerated(args.root)
    if args.write:
        for path, text in files.items():
            if not path.exists() or path.read_text() != text:
                path.write_text(text)
        print("wrote " + ", ".join(str(p) for p in files))
        return 0
    stale = [str(p) for p, new in files.items() if not p.exists() or p.read_text() != new]
    if stale:
        print(f"out of date: {', '.join(stale)}; run python -m irld_ros.node.param_docs --write", file=sys.stderr)
        return 1
    print("config/estimator.yaml, docs/parameters.md and the generated blocks are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
