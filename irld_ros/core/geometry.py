"""Grid geometry: cells <-> metric poses in the map frame (as nav_msgs/MapMetaData).

Convention (shared by the node, bags and simulation):

- The map frame's origin is the *bottom-left* corner of cell (H-1, 0), i.e. the
  OccupancyGrid convention: OccupancyGrid row ``i`` (data index ``i * W + j``) covers
  ``y in [origin_y + i * res, origin_y + (i+1) * res)``.
- A TileMap lists rows top first, so TileMap row ``r`` is OccupancyGrid row ``H-1-r``.
- Actions in the map frame: up = +y, right = +x, down = -y, left = -x, stay = no motion.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from .bounds import MAX_SPEED
from .errors import ParameterError

ACTION_DIRECTIONS = np.array([(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)])
"""Unit (vx, vy) of up, right, down, left in the map frame."""


@dataclass(frozen=True)
class GridGeometry:
    """Where the grid lies in the map frame.

    Attributes:
        height, width: grid size H x W (cells).
        resolution: cell edge length (m).
        origin_x, origin_y: map-frame position of the grid's bottom-left corner (m).
        frame_id: the map frame's name.
    """

    height: int
    width: int
    resolution: float = 1.0
    origin_x: float = 0.0
    origin_y: float = 0.0
    frame_id: str = "map"

    def __post_init__(self) -> None:
        if not (isinstance(self.resolution, (int, float)) and math.isfinite(self.resolution) and self.resolution > 0):
            raise ParameterError(f"map resolution must be a finite number > 0 (m/cell), got {self.resolution!r}")
        for what, value in (("origin_x", self.origin_x), ("origin_y", self.origin_y)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ParameterError(f"map {what} must be a finite number (m), got {value!r}")
        if not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in (self.height, self.width)):
            raise ParameterError(f"grid size must be integers, got {self.height!r} x {self.width!r}")
        if self.height < 1 or self.width < 1:
            raise ParameterError(f"grid size must be at least 1 x 1, got {self.height} x {self.width}")

    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        """Map-frame (x, y) of the centre of TileMap cell (row, col)."""
        x = self.origin_x + (col + 0.5) * self.resolution
        y = self.origin_y + (self.height - 1 - row + 0.5) * self.resolution
        return x, y

    def cell_of(self, x: float, y: float, *, wrap: bool = False) -> tuple[int, int] | None:
        """TileMap cell (row, col) containing map-frame point (x, y); None if off the grid or not finite.

        ``wrap``: the grid wraps around (a thesis map) and a point off it is taken into it,
        as the observation model reads a noisy pose near an edge."""
        u = (x - self.origin_x) / self.resolution
        v = (y - self.origin_y) / self.resolution
        if not (math.isfinite(u) and math.isfinite(v)):
            return None
        if wrap:
            u, v = u % self.width, v % self.height
        j, i = math.floor(u), math.floor(v)
        if not (0 <= i < self.height and 0 <= j < self.width):
            return None
        return self.height - 1 - i, j


def map_geometry(
    tile_map: Any, *, resolution: float = 1.0, origin_x: float = 0.0, origin_y: float = 0.0, frame_id: str = "map"
) -> GridGeometry:
    """Where a map's grid lies in the map frame, in ``frame_id``.

    A building map (one with a ``placement``, :class:`irld_ros.core.maps.building.Placement`)
    lies where its nav2 map does: cells of its ``cell_size`` with the grid's bottom-left
    corner at the placement's origin, whatever ``resolution`` and ``origin_*`` say.  Any
    other map has cells of ``resolution`` with that corner at (``origin_x``, ``origin_y``).
    The node (``map_file``) and ``irld-ros simulate`` both place maps by this rule.
    """
    H, W = (int(n) for n in tile_map.shape)
    placement = getattr(tile_map, "placement", None)
    if placement is not None:
        return GridGeometry(
            H, W, resolution=placement.cell_size, origin_x=placement.origin[0], origin_y=placement.origin[1], frame_id=frame_id
        )
    return GridGeometry(H, W, resolution=resolution, origin_x=origin_x, origin_y=origin_y, frame_id=frame_id)


def action_of_velocity(vx: float, vy: float, *, stay_speed: float) -> int | None:
    """Action index of an intended map-frame velocity.

    Speeds below ``stay_speed`` are "stay" (4); otherwise the nearest of up, right,
    down, left.  None if the velocity is not finite or faster than
    :data:`~irld_ros.core.bounds.MAX_SPEED` (m/s), which no person intends.
    """
    if not (math.isfinite(vx) and math.isfinite(vy)):
        return None
    speed = math.hypot(vx, vy)
    if not speed <= MAX_SPEED:
        return None
    if speed < stay_speed:
        return 4
    return int(np.argmax(ACTION_DIRECTIONS @ np.array([vx, vy])))


def velocity_of_action(action: int, *, speed: float) -> tuple[float, float]:
    """Map-frame (vx, vy) of an action at ``speed`` (zero for stay)."""
    if action == 4:
        return 0.0, 0.0
    vx, vy = ACTION_DIRECTIONS[action]
    return float(vx * speed), float(vy * speed)
