"""node/queries.py: get_capability and evaluate_path answered from an estimate, without ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from irld_ros.core.errors import QueryError
from irld_ros.core.estimators import Estimate
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import WALL
from irld_ros.core.maps.checks import build_map
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.queries import capability_at, evaluate_path, path_cells

GEOMETRY = GridGeometry(7, 7, resolution=0.5, origin_x=-1.0, origin_y=2.0)


def estimate(p_land: float, p_pit: float, *, pit_known: bool = True, tile_names=("land", "pit")) -> Estimate:
    """An estimate where intended moves happen with ``p_land`` / ``p_pit``, else the person stays."""
    K = len(tile_names)
    probs = np.zeros((K, 5, 5))
    for k, p in enumerate((p_land, p_pit)[:K]):
        probs[k] = np.diag([p] * 4 + [1.0])
        probs[k, :4, 4] = 1.0 - p
    known = np.ones((K, 5), dtype=bool)
    if not pit_known:
        known[1] = False
    S = 49
    return Estimate(
        method="test",
        tile_names=tuple(tile_names),
        theta=np.log(probs + 1e-12),
        probs=probs,
        prob_std=np.full((K, 5, 5), 0.04),
        information_share=np.ones(K),
        identifiable=known[:, :4].all(axis=1),
        reward=np.zeros(S),
        Q=np.zeros((S, 5)),
        V=np.zeros(S),
        pi=np.full((S, 5), 0.2),
        log_likelihood={},
        iterations=1,
        converged=True,
        wall_time_s=0.0,
        action_identifiable=known,
    )


def centre(r: int, c: int) -> tuple[float, float]:
    return GEOMETRY.cell_center(r, c)


def test_capability_by_points_and_by_cells_agree_and_say_what_is_known():
    tm = designed_map()
    est = estimate(0.8, 0.0, pit_known=False)
    by_point = capability_at(tm, GEOMETRY, est, frame_id="map", points=np.array([centre(2, 2), centre(0, 3)]))
    assert by_point.value == [-1, 20] and by_point.known == [False, True] and by_point.tile_type == ["pit", "land"]
    assert by_point.std == [-1, 2]  # 100 * sqrt(4 * 0.04^2) / 4 = 2
    assert (by_point.cell_x, by_point.cell_y) == ([2, 3], [4, 6])
    by_cell = capability_at(tm, GEOMETRY, est, cell_x=[2, 3], cell_y=[4, 6])
    assert by_cell == by_point
    assert capability_at(tm, GEOMETRY, None, cell_x=[0], cell_y=[0]).value == [-1]


def test_a_land_path_is_the_product_of_its_steps_and_the_pit_ring_stops_it():
    tm = designed_map()
    est = estimate(0.8, 0.0)
    land = evaluate_path(tm, GEOMETRY, est, frame_id="map", points=np.array([centre(0, 0), centre(0, 4)]))
    assert land.step_action == ["right"] * 4 and land.cell_x == [0, 1, 2, 3, 4]
    assert land.completion_probability == pytest.approx(0.8**4) and land.expected_steps == pytest.approx(4 / 0.8)
    assert land.known
    pits = evaluate_path(tm, GEOMETRY, est, frame_id="", points=np.array([centre(3, 0), centre(3, 3)]))
    assert pits.step_probability == pytest.approx([0.8, 0.8, 0.0]) and pits.completion_probability == 0.0
    assert math.isinf(pits.expected_steps)


def test_a_step_from_unidentified_terrain_is_unknown_and_so_is_the_path():
    tm = designed_map()
    answer = evaluate_path(tm, GEOMETRY, estimate(0.8, 0.0, pit_known=False), frame_id="map", points=np.array([centre(3, 0), centre(3, 3)]))
    assert answer.step_known == [True, True, False] and math.isnan(answer.step_probability[2])
    assert not answer.known and math.isnan(answer.completion_probability) and math.isnan(answer.expected_steps)


def test_waypoints_and_a_dense_path_cross_the_same_cells_and_a_wrap_step_is_one_move():
    sparse = path_cells(np.array([centre(0, 0), centre(0, 3), centre(3, 3)]), GEOMETRY)
    dense = path_cells(np.array([centre(0, 0) + np.array([0.05 * i, 0.0]) for i in range(31)] + [centre(3, 3)]), GEOMETRY)
    assert sparse.tolist() == dense.tolist() == [[0, 0], [0, 1], [0, 2], [0, 3], [1, 3], [2, 3], [3, 3]]
    tm = designed_map()  # wraps: the left edge's neighbour is the right edge
    across = evaluate_path(tm, GEOMETRY, estimate(0.8, 0.0), frame_id="map", points=np.array([centre(0, 0), centre(0, 6)]))
    assert across.step_action == ["left"] and across.cell_x == [0, 6]


def test_a_move_into_a_wall_is_impossible_for_certain():
    tiles = np.zeros((1, 3), dtype=np.int64)
    kind = np.zeros((1, 3), dtype=np.int8)
    kind[0, 2] = WALL
    from irld_ros.core.gridworld import closed_into

    rewards = np.zeros((1, 3))
    rewards[0, 0] = 1.0
    tm = build_map(tiles, ["land"], rewards, wrap=False, kind=kind, closed=closed_into(kind), starts=np.array([[0, 1]]))
    geo = GridGeometry(1, 3)
    answer = evaluate_path(tm, geo, estimate(0.9, 0.0, tile_names=("land",)), frame_id="map", points=np.array([[0.5, 0.5], [2.5, 0.5]]))
    assert answer.step_probability == pytest.approx([0.9, 0.0]) and answer.known and answer.completion_probability == 0.0
    wall = capability_at(tm, geo, None, cell_x=[2], cell_y=[0])
    assert (wall.value, wall.std, wall.tile_type, wall.known) == ([100], [0], ["wall"], [True])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"frame_id": "odom", "points": np.array([[0.0, 3.0]])}, "the query is in frame 'odom', the map is in 'map'"),
        ({"points": np.array([[2.5, 3.0]])}, r"point 0 at \(2.5, 3\) is off the map, which spans x -1 .. 2.5, y 2 .. 5.5"),
        ({"points": np.array([[0.0, 3.0], [np.nan, 3.0]])}, r"point 1 is \(nan, 3.0\): coordinates must be finite numbers"),
        ({}, "names no points and no cells"),
        ({"points": np.array([[0.0, 3.0]]), "cell_x": [0], "cell_y": [0]}, "give points or cells, not both"),
        ({"cell_x": [0, 1], "cell_y": [0]}, "cell_x has 2 entries and cell_y 1"),
        ({"cell_x": [7], "cell_y": [0]}, r"cell 0 \(7, 0\) is off the 7 x 7 grid"),
    ],
)
def test_a_bad_capability_query_names_the_bad_input(kwargs, message):
    with pytest.raises(QueryError, match=message):
        capability_at(designed_map(), GEOMETRY, None, **kwargs)


@pytest.mark.parametrize(
    ("frame", "points", "message"),
    [
        ("map", np.zeros((0, 2)), "the path has no poses"),
        ("base_link", np.array([[0.0, 3.0]]), "the path is in frame 'base_link', the map is in 'map'"),
        ("map", np.array([[0.0, 3.0], [0.0, 1.0]]), r"pose 1 at \(0, 1\) is off the map"),
        ("map", np.array([[0.0, 3.0], [np.inf, 3.0]]), "coordinates must be finite numbers"),
        ("map", np.array([[-0.75, 5.25], [-0.25, 4.75]]), "passes through the corner of cells .* not diagonal"),
    ],
)
def test_a_bad_path_names_the_bad_input(frame, points, message):
    with pytest.raises(QueryError, match=message):
        evaluate_path(designed_map(), GEOMETRY, estimate(0.8, 0.0), frame_id=frame, points=points)


def test_a_one_cell_path_has_no_steps_and_certainly_completes():
    answer = evaluate_path(designed_map(), GEOMETRY, estimate(0.8, 0.0), frame_id="map", points=np.array([centre(0, 0)]))
    assert answer.step_probability == [] and answer.completion_probability == 1.0 and answer.expected_steps == 0.0
