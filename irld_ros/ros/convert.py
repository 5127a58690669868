"""ROS messages <-> core types.

- poses -> cells and TwistStamped -> actions by :class:`GridGeometry` (docs/interfaces.md);
- nav_msgs/OccupancyGrid + goal <-> :class:`TileMap` (values as tile types), or a ``map``
  OccupancyGrid read as nav2 occupancy + a ``regions`` OccupancyGrid -> a building map;
- the person-model fields of an estimate (:func:`irld_ros.node.person_model.person_model_fields`)
  <-> irld_msgs/PersonModel;
- the capability grid -> nav_msgs/OccupancyGrid and visualization_msgs/MarkerArray.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from nav_msgs.msg import MapMetaData, OccupancyGrid
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension, MultiArrayLayout
from visualization_msgs.msg import Marker, MarkerArray

from irld_msgs.msg import PersonModel

from ..core.bounds import check_cells
from ..core.errors import MapError
from ..core.geometry import GridGeometry
from ..core.gridworld import OUTSIDE, WORLD, TileMap, closed_into
from ..core.maps.building import Placement, building_tile_map
from ..core.maps.checks import build_map
from ..core.maps.nav2 import OCCUPIED, Nav2Map
from ..interfaces import UNKNOWN, Qos
from ..node.person_model import FIELDS

# ------------------------------------------------------------------ time


def stamp_to_ns(stamp: Time) -> int:
    """Header stamp as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds as a header stamp."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


# ------------------------------------------------------------------ inputs


def geometry_of_grid(msg: OccupancyGrid) -> GridGeometry:
    """Geometry of an OccupancyGrid (origin orientation is assumed to be identity).

    Raises:
        MapError: the grid has no cells or more than :data:`~irld_ros.core.bounds.MAX_CELLS`.
    """
    info = msg.info
    check_cells(int(info.height), int(info.width), "map OccupancyGrid", MapError)
    return GridGeometry(
        height=int(info.height),
        width=int(info.width),
        resolution=float(info.resolution),
        origin_x=float(info.origin.position.x),
        origin_y=float(info.origin.position.y),
        frame_id=msg.header.frame_id,
    )


def grid_to_tile_map(
    msg: OccupancyGrid, *, value_to_tile: dict[int, str], goal: tuple[int, int], goal_reward: float, wrap: bool
) -> TileMap:
    """A TileMap from an OccupancyGrid: values -> tile types, reward ``goal_reward`` at ``goal``.

    The tile types are the names ``value_to_tile`` gives the values the grid has, in the
    mapping's order (a name of a value no cell has is no tile type of the map).  Unknown
    cells (-1) that ``value_to_tile`` does not map are outside the person's world: never
    entered, a move into one stays (:attr:`TileMap.kind`).

    Every cell of the world but the goal is a start.  The grid's size is checked against
    :data:`~irld_ros.core.bounds.MAX_CELLS` before any per-cell work, and the cells are
    converted by array lookup.

    Raises:
        MapError: naming the problem (empty, too large or inconsistent grid, an unmapped
            value, a non-positive resolution, or the goal off the grid).
    """
    tiles, names, kind = grid_tiles(msg, value_to_tile)
    H, W = tiles.shape
    r, c = goal
    if not (0 <= r < H and 0 <= c < W):
        raise MapError(f"goal cell {list(goal)} is outside the {H} x {W} map")
    rewards = np.zeros((H, W))
    rewards[r, c] = float(goal_reward)
    in_world = np.ones((H, W), dtype=bool) if kind is None else kind == WORLD
    in_world[r, c] = False
    starts = None if goal_reward > 0 else np.argwhere(in_world)
    return build_map(
        tiles,
        names,
        rewards,
        starts=starts,
        wrap=wrap,
        name="map_topic",
        legend={n: chr(ord("A") + i) for i, n in enumerate(names)},
        source="map topic",
        kind=kind,
        closed=None if kind is None else closed_into(kind),
    )


def grid_tiles(msg: OccupancyGrid, value_to_tile: dict[int, str]) -> tuple[np.ndarray, list[str], np.ndarray | None]:
    """Tile-type index per TileMap cell (rows top first; int (H, W)), the tile-type names and
    the cell kinds (None when every cell is in the world) of an OccupancyGrid (see
    :func:`grid_to_tile_map`): the checks that need no goal, the cell bound first.

    Raises:
        MapError: empty, too large or inconsistent grid, a non-positive resolution or an
            unmapped value.
    """
    values = checked_values(msg, "map")
    present = set(np.unique(values).tolist())
    outside = UNKNOWN in present and UNKNOWN not in value_to_tile
    if outside and present == {UNKNOWN}:
        raise MapError("map OccupancyGrid has only unknown cells (-1): no cell is part of the person's world")
    names = list(dict.fromkeys(name for v, name in value_to_tile.items() if v in present))
    lut = np.full(256, -1, dtype=np.int64)  # the int8 value's byte -> tile-type index
    for v, name in value_to_tile.items():
        if v in present:
            lut[v & 0xFF] = names.index(name)
    tiles = lut[values.view(np.uint8)]
    kind = None
    if outside:
        unknown = values == UNKNOWN
        kind = np.where(unknown, OUTSIDE, WORLD).astype(np.int8)
        tiles[unknown] = 0
    if (tiles < 0).any():
        bad = int(values.reshape(-1)[np.argmax(tiles.reshape(-1) < 0)])
        raise MapError(f"map OccupancyGrid has value {bad} that occupancy_tiles does not map (it maps {sorted(value_to_tile)})")
    return tiles, names, kind


def checked_values(msg: OccupancyGrid, what: str) -> np.ndarray:
    """The values of the ``what`` OccupancyGrid, rows top first (int8 (H, W)), after the checks
    that need nothing else: the cell bound first, the data length, a resolution > 0.

    Raises:
        MapError: naming ``what`` and the problem.
    """
    H, W = int(msg.info.height), int(msg.info.width)
    check_cells(H, W, f"{what} OccupancyGrid", MapError)
    if len(msg.data) != H * W:
        raise MapError(f"{what} OccupancyGrid has {len(msg.data)} data values for a {H} x {W} grid")
    if not (math.isfinite(msg.info.resolution) and msg.info.resolution > 0):
        raise MapError(f"{what} OccupancyGrid resolution must be > 0 m/cell, got {msg.info.resolution!r}")
    return np.asarray(msg.data, dtype=np.int8).reshape(H, W)[::-1]


def nav2_map_of_grid(msg: OccupancyGrid) -> Nav2Map:
    """A ``map`` OccupancyGrid read as nav2 occupancy (:mod:`irld_ros.core.maps.nav2` codes:
    100 wall, -1 unknown, 0..99 free): values in image order, resolution, origin (x, y and
    the yaw of its orientation), as map_server publishes a map file.  The float32
    resolution is read as the shortest decimal that rounds to it (0.05, not
    0.0500000007), the map file's own value, so the person grid is the one the file makes.

    Raises:
        MapError: as :func:`checked_values`, or a value outside -1..100.
    """
    values = checked_values(msg, "map")
    bad = (values < -1) | (values > OCCUPIED)
    if bad.any():
        raise MapError(f"map OccupancyGrid has value {int(values[bad][0])}, not a nav2 occupancy (-1 unknown, 0..100)")
    o = msg.info.origin
    yaw = 2.0 * math.atan2(float(o.orientation.z), float(o.orientation.w))
    resolution = float(np.format_float_positional(np.float32(msg.info.resolution), unique=True))
    return Nav2Map(values, resolution, (float(o.position.x), float(o.position.y), yaw), "raw", "map topic")


def region_labels_of_grid(msg: OccupancyGrid, value_to_tile: dict[int, str]) -> tuple[np.ndarray, list[str]]:
    """Region label per cell of a ``regions`` OccupancyGrid (rows top first; int (H, W), an index
    into the names) and the tile-type names: those ``value_to_tile`` gives the values the grid
    has, in the mapping's order.

    Raises:
        MapError: as :func:`checked_values`, or a value ``value_to_tile`` does not map.
    """
    values = checked_values(msg, "regions")
    present = set(np.unique(values).tolist())
    missing = sorted(present - set(value_to_tile))
    if missing:
        raise MapError(f"regions OccupancyGrid has value {missing[0]} that region_tiles does not map (it maps {sorted(value_to_tile)})")
    names = list(dict.fromkeys(name for v, name in value_to_tile.items() if v in present))
    lut = np.zeros(256, dtype=np.int64)  # the int8 value's byte -> tile-type index
    for v, name in value_to_tile.items():
        if v in present:
            lut[v & 0xFF] = names.index(name)
    return lut[values.view(np.uint8)], names


def grids_to_building_map(
    grid: OccupancyGrid,
    regions: OccupancyGrid,
    *,
    value_to_tile: dict[int, str],
    goal: tuple[float, float],
    goal_reward: float,
    cell_size: float,
) -> TileMap:
    """The person-scale map of a ``map`` OccupancyGrid (nav2 occupancy, :func:`nav2_map_of_grid`)
    and a ``regions`` OccupancyGrid on the same grid (values -> tile types by ``value_to_tile``,
    :func:`region_labels_of_grid`), coarsened to ``cell_size`` (0: the map's resolution) by the
    building maps' rule (:func:`~irld_ros.core.maps.building.building_tile_map`), with reward
    ``goal_reward`` at the map-frame point ``goal``; placed on the map's grid, so
    ``~/capability_map_fine`` is on it.

    Raises:
        MapError: naming the problem (either grid bad, the grids differ in size, resolution,
            origin or frame, an unmapped region value, a goal in a wall, unknown or off the map).
    """
    nav2 = nav2_map_of_grid(grid)
    labels, names = region_labels_of_grid(regions, value_to_tile)
    if labels.shape != nav2.shape:
        raise MapError(
            f"regions OccupancyGrid is {labels.shape[1]} x {labels.shape[0]} cells, the map is {nav2.shape[1]} x {nav2.shape[0]}"
        )
    a, b = grid.info, regions.info
    same = (a.resolution, a.origin.position.x, a.origin.position.y) == (b.resolution, b.origin.position.x, b.origin.position.y)
    if not same or grid.header.frame_id != regions.header.frame_id:
        raise MapError(
            f"regions OccupancyGrid lies elsewhere than the map (resolution {b.resolution:g} m at ({b.origin.position.x:g},"
            f" {b.origin.position.y:g}) in {regions.header.frame_id!r}, the map's {a.resolution:g} m at"
            f" ({a.origin.position.x:g}, {a.origin.position.y:g}) in {grid.header.frame_id!r})"
        )
    return building_tile_map(
        nav2,
        labels,
        names,
        cell_size=cell_size if cell_size > 0 else nav2.resolution,
        default_tile=names[0],
        goals=[(goal[0], goal[1], goal_reward)],
        name="map_topic",
        source="map topic",
    )


def _grid_msg(values: np.ndarray, geometry: GridGeometry, stamp: Time | None, map_load_time: Time | None = None) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = geometry.frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    info = MapMetaData()
    info.resolution = float(geometry.resolution)
    info.width, info.height = int(geometry.width), int(geometry.height)
    info.origin.position.x, info.origin.position.y = float(geometry.origin_x), float(geometry.origin_y)
    info.origin.orientation.w = 1.0
    if map_load_time is not None:
        info.map_load_time = map_load_time
    elif stamp is not None:
        info.map_load_time = stamp
    msg.info = info
    msg.data = values[::-1].reshape(-1).astype(np.int8).tolist()  # OccupancyGrid rows bottom first
    return msg


def grid_values(msg: OccupancyGrid) -> np.ndarray:
    """OccupancyGrid data as an (H, W) int array with TileMap rows (top first)."""
    return np.asarray(msg.data, dtype=np.int64).reshape(int(msg.info.height), int(msg.info.width))[::-1]


# ------------------------------------------------------------------ outputs


def goal_posterior_msg(episodes: list[int], posterior: list[list[float]]) -> Float64MultiArray:
    """``~/goal_posterior``: one row per episode of the current candidate set, its id and the
    posterior probability of each candidate (in the ``goal_candidates`` order);
    dims ``episode`` (E) and ``episode_id,candidates`` (1 + G), row-major."""
    rows = [[float(e), *p] for e, p in zip(episodes, posterior)]
    width = 1 + (len(posterior[0]) if posterior else 0)
    dims = [
        MultiArrayDimension(label="episode", size=len(rows), stride=len(rows) * width),
        MultiArrayDimension(label="episode_id,candidates", size=width, stride=width),
    ]
    return Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=0), data=[v for r in rows for v in r])


def person_model_msg(fields: dict[str, Any], frame_id: str, stamp: Time | None) -> PersonModel:
    """``~/person_model``: the person-model fields (:data:`~irld_ros.node.person_model.FIELDS`) with a header."""
    msg = PersonModel(**{name: fields[name] for name in FIELDS})
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def fields_of_person_model(msg: Any) -> dict[str, Any]:
    """The person-model fields of a PersonModel message (rclpy's, or a bag reader's object with
    the same attributes), as :func:`~irld_ros.node.person_model.person_model_fields` returns them."""
    return {name: _plain(getattr(msg, name)) for name in FIELDS}


def _plain(value: Any) -> Any:
    """A message field as plain Python: str, int, float, bool, or a list of them."""
    if isinstance(value, str):
        return value
    if hasattr(value, "tolist"):  # array.array, numpy arrays and scalars
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def capability_msg(grid: np.ndarray, geometry: GridGeometry, stamp: Time | None, *, map_load_time: Time | None = None) -> OccupancyGrid:
    """The capability grid (TileMap rows, -1..100) as an OccupancyGrid on the map's grid.

    ``header.stamp`` is the time of the newest data of the estimate; ``info.map_load_time``
    the time the map was loaded (``map_load_time``; ``stamp`` where it is not given).
    """
    return _grid_msg(np.asarray(grid, dtype=np.int64), geometry, stamp, map_load_time)


def capability_fine_msg(
    grid: np.ndarray, placement: Placement, frame_id: str, stamp: Time | None, *, map_load_time: Time | None = None
) -> OccupancyGrid:
    """A building map's capability grid on its nav2 map's pixels (:meth:`Placement.fine_capability`:
    occupied 100, unknown -1), with that map's resolution, origin and yaw, in ``frame_id``:
    the grid a nav2 costmap's static layer reads (docs/maps.md)."""
    fine = placement.fine
    H, W = fine.shape
    geometry = GridGeometry(H, W, resolution=fine.resolution, origin_x=fine.origin[0], origin_y=fine.origin[1], frame_id=frame_id)
    msg = _grid_msg(placement.fine_capability(grid), geometry, stamp, map_load_time)
    yaw = float(fine.origin[2])
    msg.info.origin.orientation.z, msg.info.origin.orientation.w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
    return msg


MAX_MARKER_CUBES = 65_536
"""Most cubes in the RViz heat map: a larger grid is shown in square blocks of cells."""


def capability_markers(grid: np.ndarray, geometry: GridGeometry, stamp: Time | None, *, ns: str = "capability") -> MarkerArray:
    """An RViz heat map: one CUBE_LIST, white (0) .. red (100), grey where unknown.

    A grid of more than :data:`MAX_MARKER_CUBES` cells is shown in b x b blocks (the
    smallest b that fits), each with the highest capability value of its cells, i.e.
    the least capable.
    """
    grid = np.asarray(grid, dtype=np.int64)
    H, W = grid.shape
    b = 1
    while math.ceil(H / b) * math.ceil(W / b) > MAX_MARKER_CUBES:
        b += 1
    if b > 1:
        padded = np.full((math.ceil(H / b) * b, math.ceil(W / b) * b), -1, dtype=np.int64)
        padded[:H, :W] = grid
        grid = padded.reshape(padded.shape[0] // b, b, padded.shape[1] // b, b).max(axis=(1, 3))
    m = Marker()
    m.header.frame_id = geometry.frame_id
    if stamp is not None:
        m.header.stamp = stamp
    m.ns, m.id = ns, 0
    m.type, m.action = Marker.CUBE_LIST, Marker.ADD
    m.pose.orientation.w = 1.0
    res = float(geometry.resolution) * b
    m.scale.x = m.scale.y = 0.95 * res
    m.scale.z = 0.02 * res
    rows, cols = np.divmod(np.arange(grid.size), grid.shape[1])
    xs = geometry.origin_x + (cols + 0.5) * res
    ys = geometry.origin_y + H * geometry.resolution - (rows + 0.5) * res
    grey = ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.6)
    m.points = [Point(x=x, y=y, z=0.0) for x, y in zip(xs.tolist(), ys.tolist())]
    m.colors = [grey if v < 0 else ColorRGBA(r=1.0, g=1.0 - v / 100.0, b=1.0 - v / 100.0, a=0.8) for v in grid.reshape(-1).tolist()]
    return MarkerArray(markers=[m])


def rclpy_qos(qos: Qos) -> QoSProfile:
    """The rclpy QoSProfile of an :class:`irld_ros.interfaces.Qos`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if qos.history == "keep_all" else HistoryPolicy.KEEP_LAST,
        depth=max(1, qos.depth),
        reliability=ReliabilityPolicy.BEST_EFFORT if qos.reliability == "best_effort" else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.durability == "transient_local" else DurabilityPolicy.VOLATILE,
    )
