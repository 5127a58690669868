"""Coarsening a fine building map to the person grid: walls, doorways, regions, geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from irld_ros.core.errors import MapError
from irld_ros.core.gridworld import OUTSIDE, WALL, WORLD
from irld_ros.core.maps.building import NO_REGION, coarse_axes, coarsen, person_grid_of
from irld_ros.core.maps.nav2 import load_nav2_map

NAV2 = Path(__file__).resolve().parents[1] / "fixtures" / "nav2"
UP, RIGHT, DOWN, LEFT = range(4)


def test_a_thin_wall_separates_cells_and_its_doorway_stays_open():
    # 2 m x 2 m at 0.05 m: a 1-pixel wall at x = 1.0 m from y = 0 up to y = 1.5 m; above it, a 0.5 m doorway
    values = np.zeros((40, 40), dtype=np.int8)
    values[10:, 20] = 100
    grid = coarsen(values, 0.05, (0.0, 0.0), cell_size=0.5)
    assert grid.shape == (4, 4) and (grid.kind == WORLD).all()
    # between columns 1 and 2: closed in rows 1-3 (the wall), open in row 0 (the doorway)
    assert grid.closed[:, 1, RIGHT].tolist() == [False, True, True, True]
    assert grid.closed[:, 2, LEFT].tolist() == [False, True, True, True]
    assert not grid.closed[1:3, 0, RIGHT].any() and not grid.closed[1:, 1, UP].any()
    # the grid edge is closed in every direction
    assert grid.closed[0, :, UP].all() and grid.closed[-1, :, DOWN].all()
    assert grid.closed[:, 0, LEFT].all() and grid.closed[:, -1, RIGHT].all()


def test_solid_walls_and_unknown_space_are_not_part_of_the_world():
    values = np.zeros((20, 20), dtype=np.int8)
    values[:10, :10] = 100  # top-left person cell: solid wall
    values[:10, 10:] = -1  # top-right: unknown
    values[10:, 10:15] = -1  # bottom-right: half unknown, half free -> still world (share 0.5)
    grid = coarsen(values, 0.05, (0.0, 0.0), cell_size=0.5)
    assert grid.kind.tolist() == [[WALL, OUTSIDE], [WORLD, WORLD]]
    # moves into the wall and into the unknown cell are closed; the free cells are joined
    assert grid.closed[1, 0, UP] and grid.closed[1, 1, UP] and not grid.closed[1, 0, RIGHT]
    assert grid.closed[0, 0].all() and grid.closed[0, 1].all()


def test_tile_type_is_the_majority_of_the_free_pixels_labels():
    values = np.zeros((10, 20), dtype=np.int8)
    labels = np.full((10, 20), NO_REGION)
    labels[:, :7] = 0  # 70 % of the left cell is region 0
    labels[:, 7:10] = 1
    labels[:4, 10:] = 1  # 40 % of the right cell
    grid = coarsen(values, 0.05, (0.0, 0.0), cell_size=0.5, labels=labels, n_labels=2)
    assert grid.label.tolist() == [[0, 1]]
    labels[:, 10:] = NO_REGION
    assert coarsen(values, 0.05, (0, 0), cell_size=0.5, labels=labels, n_labels=2).label.tolist() == [[0, NO_REGION]]


def test_a_resolution_that_does_not_divide_the_cell_assigns_pixels_by_their_centres():
    rows, cols, shape = coarse_axes((1674, 1006), 0.03, 0.5)
    assert shape == (101, 61)  # ceil(1674 * 0.03 / 0.5), ceil(1006 * 0.03 / 0.5)
    widths = np.bincount(cols)
    assert set(widths[:-1]) <= {16, 17} and widths.sum() == 1006
    assert rows[-1] == shape[0] - 1 and rows[0] == 0 and np.all(np.diff(rows) >= 0)


def test_cells_of_points_follow_the_map_frame():
    grid = coarsen(np.zeros((20, 40), dtype=np.int8), 0.05, (-1.0, 2.0), cell_size=0.5)
    assert grid.shape == (2, 4)
    assert grid.cell_of_point(-0.9, 2.1) == (1, 0)  # bottom-left
    assert grid.cell_of_point(0.9, 2.9) == (0, 3)  # top-right
    assert grid.cell_of_point(1.1, 2.1) is None and grid.cell_of_point(-1.1, 2.1) is None


def test_the_depot_with_its_speed_mask_as_regions():
    depot = load_nav2_map(NAV2 / "depot.yaml")
    legend = {0: None, 127: "slow", 191: "fast", 205: None, 254: None}
    grid, names = person_grid_of(depot, cell_size=0.5, regions=[(NAV2 / "depot_speed.pgm", legend)], source="depot")
    assert grid.shape == (31, 61) and names == ["slow", "fast"]
    assert {int(v) for v in np.unique(grid.label)} == {NO_REGION, 0, 1}
    assert grid.closed.any() and (grid.kind == WORLD).mean() > 0.9


def test_region_images_must_match_the_map_and_list_every_label(tmp_path):
    depot = load_nav2_map(NAV2 / "depot.yaml")
    small = tmp_path / "small.png"
    Image.fromarray(np.zeros((5, 5), dtype=np.uint8)).save(small)
    with pytest.raises(MapError, match="region image 'small.png' is 5 x 5 pixels, the map is 604 x 307"):
        person_grid_of(depot, cell_size=0.5, regions=[(small, {0: "x"})], source="depot")
    with pytest.raises(MapError, match="has label 127, which its legend does not list"):
        person_grid_of(
            depot, cell_size=0.5, regions=[(NAV2 / "depot_speed.pgm", {0: None, 191: "a", 205: None, 254: None})], source="depot"
        )
    with pytest.raises(MapError, match="legend key 'grey' must be a grey level"):
        person_grid_of(depot, cell_size=0.5, regions=[(NAV2 / "depot_speed.pgm", {"grey": "a"})], source="depot")
    with pytest.raises(MapError, match="cell_size 0.01 m must be at least the map's resolution 0.05 m"):
        coarsen(depot.values, 0.05, (0, 0), cell_size=0.01)
