"""ROS messages <-> core types.

- poses -> cells and TwistStamped -> actions by :class:`GridGeometry` (docs/interfaces.md);
- nav_msgs/OccupancyGrid + goal <-> :class:`TileMap`;
- an :class:`Estimate` -> std_msgs/Float64MultiArray with a labelled layout;
- the capability grid -> nav_msgs/OccupancyGrid and visualization_msgs/MarkerArray.

Layout of ``~/transition_parameters`` (and ``~/transition_parameter_std``): the
``MultiArrayLayout`` of :func:`irld_ros.interfaces.transition_array_layout`, strides
K * 25, 25, 5, so ``data[k * 25 + a * 5 + o]`` = P(outcome o | tile type k, intended
action a) (the table in docs/interfaces.md is generated from it).
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped, TwistStamped
from nav_msgs.msg import MapMetaData, OccupancyGrid
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension, MultiArrayLayout
from visualization_msgs.msg import Marker, MarkerArray

from ..core.bounds import check_cells
from ..core.errors import MapError
from ..core.geometry import GridGeometry, action_of_velocity
from ..core.gridworld import OUTSIDE, WORLD, TileMap, build_map, closed_into
from ..core.maps.building import Placement
from ..interfaces import UNKNOWN, Qos, transition_array_layout

# ------------------------------------------------------------------ time


def stamp_to_ns(stamp: Time) -> int:
    """Header stamp as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds as a header stamp."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


# ------------------------------------------------------------------ inputs


def pose_to_cell(msg: PoseStamped, geometry: GridGeometry) -> tuple[int, int] | None:
    """TileMap cell of a pose's position; None if not finite or off the grid."""
    p = msg.pose.position
    return geometry.cell_of(p.x, p.y)


def pose_is_finite(msg: PoseStamped) -> bool:
    """All position and orientation fields are finite."""
    p, q = msg.pose.position, msg.pose.orientation
    return all(math.isfinite(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w))


def twist_to_action(msg: TwistStamped, *, stay_speed: float) -> int | None:
    """Action index of an intended velocity (linear.x, linear.y); None if not finite."""
    v = msg.twist.linear
    if not math.isfinite(v.z):
        return None
    return action_of_velocity(v.x, v.y, stay_speed=stay_speed)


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
    H, W = int(msg.info.height), int(msg.info.width)
    check_cells(H, W, "map OccupancyGrid", MapError)
    if len(msg.data) != H * W:
        raise MapError(f"map OccupancyGrid has {len(msg.data)} data values for a {H} x {W} grid")
    if not (math.isfinite(msg.info.resolution) and msg.info.resolution > 0):
        raise MapError(f"map OccupancyGrid resolution must be > 0 m/cell, got {msg.info.resolution!r}")
    values = np.asarray(msg.data, dtype=np.int8).reshape(H, W)[::-1]  # TileMap rows top first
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


def _layout(tile_names: tuple[str, ...]) -> MultiArrayLayout:
    """The labelled layout of ``~/transition_parameters`` (:func:`irld_ros.interfaces.transition_array_layout`)."""
    dims = [MultiArrayDimension(label=label, size=size, stride=stride) for label, size, stride in transition_array_layout(tile_names)]
    return MultiArrayLayout(dim=dims, data_offset=0)


def array_msg(values: np.ndarray, tile_names: tuple[str, ...]) -> Float64MultiArray:
    """A (K, 5, 5) array as Float64MultiArray with the labelled layout."""
    return Float64MultiArray(layout=_layout(tile_names), data=np.asarray(values, dtype=np.float64).reshape(-1).tolist())


def array_of_msg(msg: Float64MultiArray) -> tuple[np.ndarray, tuple[str, ...]]:
    """(K, 5, 5) array and tile-type names of a ``~/transition_parameters`` message."""
    dims = msg.layout.dim
    names = tuple(dims[0].label.partition(":")[2].split(",")) if dims else ()
    shape = tuple(int(d.size) for d in dims)
    return np.asarray(msg.data, dtype=np.float64).reshape(shape), names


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
