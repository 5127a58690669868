"""Reading a map file: the YAML grid format, a building map or a bare nav2 map, told apart by their keys."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..bounds import load_yaml, read_text, shorten
from ..errors import MapError
from ..gridworld import TileMap
from .building import bare_nav2_building, is_bare_nav2_yaml, is_building_yaml, parse_building
from .grid_yaml import parse_map


def load_map(path: str | Path, *, goal: Any = None) -> TileMap:
    """Read a map YAML file, within the bounds of :mod:`irld_ros.core.bounds`: the documented
    grid format, a building map that names a nav2 map (:mod:`irld_ros.core.maps.building`), or a
    bare nav2 map_server YAML, read as the building map ``{map: <that file>}`` with the defaults.

    Args:
        goal: map-frame ``(x, y, reward)`` (:data:`~irld_ros.core.maps.building.MapGoal`),
            replacing a building map's goals; a nav2 map has none of its own (without ``goal``:
            :class:`~irld_ros.core.errors.MissingGoalError`).  A grid map refuses it (its goals are cells).
    """
    text = read_text(path, "map file", MapError)
    data = load_yaml(text, f"map file {shorten(str(path))!r}", MapError)
    if is_bare_nav2_yaml(data):
        data = bare_nav2_building(path)
    if is_building_yaml(data):
        return parse_building(data, str(path), Path(path).parent, goal=goal)
    if goal is not None:
        raise MapError(f"{shorten(str(path))}: a goal in metres needs a nav2 or building map; a grid map's goals are cells in its YAML")
    return parse_map(data, source=str(path))
