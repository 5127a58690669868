"""ROS 2 interface metadata as rosbag2 records it: message definitions, type hashes, QoS.

- :func:`message_definition`: the complete ``ros2msg`` definition of a type in rosbag2's
  layout (the type's ``.msg`` text, then for each dependency -- depth first, sorted, each
  once -- a line of 80 ``=``, ``MSG: pkg/Type`` and its text), read from the installed
  ``share/<pkg>/msg/*.msg`` files exactly as rosbag2's local message definition source
  reads them;
- :func:`type_hash`: the RIHS01 type-description hash from ``share/<pkg>/msg/<Type>.json``;
- :func:`parse_qos`, :func:`playback_qos`: rosbag2's
  ``offered_qos_profiles`` YAML, read into :class:`irld_ros.interfaces.Qos`.

No rclpy needed.
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path
from typing import Any

from ..core.bounds import load_yaml
from ..core.errors import BagError
from ..interfaces import DURABILITY, HISTORY, RELIABILITY, Qos

SEPARATOR = "=" * 80
PRIMITIVE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    }
)
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
"""A field's type at the start of a .msg line ("pkg/Type" in "pkg/Type[] name")."""

# ------------------------------------------------------------------ type names


def canonical_type(type_name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``; BagError otherwise."""
    parts = type_name.split("/")
    if len(parts) == 2 and all(parts):
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and all(parts):
        return type_name
    raise BagError(f"message type {type_name!r} is not of the form pkg/msg/Type")


def _share_dirs(package: str) -> list[Path]:
    """Candidate ``share/<package>`` directories (ament index first, then prefixes)."""
    dirs: list[Path] = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            dirs.append(Path(get_package_share_directory(package)))
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    dirs.extend(Path(p) / "share" / package for p in prefixes)
    return dirs


@cache
def _interface_file(type_name: str, suffix: str) -> Path | None:
    pkg, ns, name = canonical_type(type_name).split("/")
    for share in _share_dirs(pkg):
        path = share / ns / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


@cache
def _msg_text(type_name: str) -> str:
    path = _interface_file(type_name, ".msg")
    if path is None:
        raise BagError(f"unknown message type {type_name!r}: no {canonical_type(type_name).split('/')[-1]}.msg is installed under share/")
    return path.read_text()


def _dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, as written (``pkg/Type``), sorted, unique."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        t = match.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@cache
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of a type in rosbag2's layout.

    The type's own .msg text first; then, depth first over sorted dependencies and each
    dependency once, ``"\\n" + 80 '=' + "\\nMSG: pkg/Type\\n"`` and its .msg text.
    """
    seen: set[str] = set()

    def expand(name: str) -> str:
        text = _msg_text(name)
        out = text
        for dep in _dependencies(text, canonical_type(name).split("/")[0]):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{SEPARATOR}\nMSG: {dep}\n" + expand(dep)
        return out

    return expand(canonical_type(type_name))


@cache
def type_hash(type_name: str) -> str:
    """The RIHS01 type-description hash of an installed type ('' if unknown, as rosbag2 writes)."""
    path = _interface_file(type_name, ".json")
    if path is None:
        return ""
    try:
        hashes = json.loads(path.read_text())["type_hashes"]
    except (OSError, ValueError, KeyError):
        return ""
    want = canonical_type(type_name)
    for entry in hashes:
        if entry.get("type_name") == want:
            return str(entry.get("hash_string", ""))
    return ""


# ------------------------------------------------------------------------- QoS


def _policy(value: Any, table: dict[str, int], what: str) -> str:
    if isinstance(value, bool):
        raise BagError(f"QoS {what} {value!r} is neither an integer nor a policy name")
    if isinstance(value, int):
        for name, code in table.items():
            if code == value:
                return name
        return "unknown"
    if isinstance(value, str) and value.lower() in table:
        return value.lower()
    raise BagError(f"QoS {what} {value!r} is not one of {sorted(table)}")


def parse_qos(text: str) -> list[Qos]:
    """Offered QoS profiles from rosbag2's YAML (integer enums or, in newer bags, names)."""
    if not text:
        return []
    data = load_yaml(text, "offered_qos_profiles", BagError)
    if not isinstance(data, list):
        raise BagError(f"offered_qos_profiles must be a YAML list of profiles, got {type(data).__name__}")
    out = []
    for entry in data:
        if not isinstance(entry, dict):
            raise BagError(f"offered_qos_profiles entry {entry!r} is not a mapping")
        out.append(
            Qos(
                reliability=_policy(entry.get("reliability", 0), RELIABILITY, "reliability"),
                durability=_policy(entry.get("durability", 0), DURABILITY, "durability"),
                history=_policy(entry.get("history", 0), HISTORY, "history"),
                depth=int(entry.get("depth", 0) or 0),
            )
        )
    return out


def playback_qos(text: str) -> Qos:
    """The QoS to offer when replaying a topic (rosbag2's rule, simplified).

    Reliability and durability of the recorded offers when they all agree, else the
    rosbag2 default (reliable, volatile); history keep_last with the recorded depth (at
    least 1, 10 when unknown).
    """
    offers = parse_qos(text)
    if not offers:
        return Qos()
    first = offers[0]
    same = all(o.reliability == first.reliability and o.durability == first.durability for o in offers)
    rel = first.reliability if same and first.reliability in ("reliable", "best_effort") else "reliable"
    dur = first.durability if same and first.durability in ("volatile", "transient_local") else "volatile"
    depth = max(o.depth for o in offers) or (1 if dur == "transient_local" else 10)
    return Qos(reliability=rel, durability=dur, history="keep_last", depth=depth)
