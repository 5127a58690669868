"""Building maps: a nav2 map, region layers and goals in metres as a TileMap with walls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.errors import MapError, MissingGoalError, ParameterError
from irld_ros.core.gridworld import OUTSIDE, WALL, WORLD, successors
from irld_ros.core.maps.building import load_building_map, parse_map_goal, region_layers
from irld_ros.core.maps.grid_yaml import map_to_dict, parse_map
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.nav2 import OCCUPIED, UNKNOWN, load_nav2_map
from irld_ros.core.scenarios import resolve_map
from irld_ros.node.capability import capability_grid

NAV2 = Path(__file__).resolve().parents[1] / "fixtures" / "nav2"
LEGEND = {0: None, 127: "slow", 191: "stairs", 205: None, 254: None}


def building(tmp_path: Path, **changes) -> Path:
    doc = {
        "map": str(NAV2 / "depot.yaml"),
        "cell_size": 0.5,
        "regions": [{"image": str(NAV2 / "depot_speed.pgm"), "legend": LEGEND}],
        "goals": [{"position": [29.0, 10.5], "reward": 10}],
        "dynamics": {"floor": {"slip": 0.1}, "slow": {"slip": 0.6}, "stairs": "stuck"},
        "avoid": ["stairs"],
    } | changes
    path = tmp_path / "depot_building.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_the_depot_at_person_scale(tmp_path):
    tile_map = resolve_map(str(building(tmp_path)))
    assert tile_map.shape == (31, 61) and tile_map.tile_names == ("floor", "slow", "stairs") and not tile_map.wrap
    assert tile_map.placement.cell_size == 0.5 and tile_map.placement.fine.shape == (307, 604)
    # the goal cell: x = 29.0 m -> column 58, y = 10.5 m -> 21 cells from the bottom -> row 9
    assert np.argwhere(tile_map.rewards > 0).tolist() == [[9, 58]]
    # no start on the avoided stairs, and every start can reach the goal
    stairs = tile_map.tile_names.index("stairs")
    assert not (tile_map.tiles[tile_map.starts[:, 0], tile_map.starts[:, 1]] == stairs).any()
    assert set(np.unique(tile_map.kind)) <= {WORLD, WALL, OUTSIDE}


def test_closed_moves_stay_in_the_cell_and_no_walk_crosses_a_wall(tmp_path):
    tile_map = load_building_map(building(tmp_path))
    succ = successors(tile_map)
    H, W = tile_map.shape
    here = np.arange(H * W)
    closed = tile_map.closed.reshape(-1, 4)
    assert (succ[:, :4][closed] == np.broadcast_to(here[:, None], (H * W, 4))[closed]).all()
    assert closed.any() and (~closed).any()
    probs = true_dynamics(tile_map)
    sim = simulate_demos(tile_map, probs, beta=5.0, gamma=0.9, n_demos=20, length=60, rng=np.random.default_rng(1))
    t = sim.transitions
    moved = t.s != t.s_next
    assert moved.any()
    # every observed move is one an open (not closed) outcome explains
    assert np.all(np.any((succ[t.s] == t.s_next[:, None]) & np.c_[~closed[t.s], np.ones(len(t.s), bool)], axis=1))
    assert not np.isin(t.s_next, np.flatnonzero(~tile_map.in_world.reshape(-1))).any()


def test_yaml_round_trip_keeps_cells_and_closed_moves(tmp_path):
    tile_map = load_building_map(building(tmp_path))
    back = parse_map(yaml.safe_load(yaml.safe_dump(map_to_dict(tile_map), sort_keys=False)), "round trip")
    np.testing.assert_array_equal(back.tiles, tile_map.tiles)
    np.testing.assert_array_equal(back.kind, tile_map.kind)
    np.testing.assert_array_equal(back.closed, tile_map.closed)
    np.testing.assert_array_equal(successors(back), successors(tile_map))


def test_walls_are_occupied_and_unknown_space_unknown_on_the_capability_map():
    doc = {
        "tiles": ["LLL", "LLL"],
        "legend": {"L": "land"},
        "goals": [{"cell": [0, 0], "reward": 5}],
        "cells": ["..#", ".?."],
        "wrap": False,
    }
    tile_map = parse_map(doc)
    grid = capability_grid(tile_map, None)
    assert grid.tolist() == [[-1, -1, 100], [-1, -1, -1]]
    succ = successors(tile_map)
    assert succ[tile_map.state_of(0, 1), 1] == tile_map.state_of(0, 1)  # into the wall: stays
    assert succ[tile_map.state_of(1, 0), 1] == tile_map.state_of(1, 0)  # into unknown space: stays


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"goals": [{"position": [40.0, 5.0], "reward": 10}]}, r"goal \(40, 5\) m is off the map"),
        ({"goals": []}, "'goals' must list at least one"),
        ({"starts": [[-1.0, 2.0]]}, r"start \(-1, 2\) m is off the map"),
        ({"cell_size": 0}, "cell_size must be a number of metres > 0, got 0"),
        ({"map": "missing.yaml"}, "the nav2 map YAML file does not exist"),
        ({"regions": [{"image": str(NAV2 / "depot_speed.pgm"), "legend": {0: "x"}}]}, "has label 127, which its legend does not list"),
        ({"elevator": 1}, "unknown keys"),
        ({"avoid": ["lava"]}, "'avoid' must list tile types of the map"),
    ],
)
def test_bad_building_maps_name_the_file_and_the_value(tmp_path, changes, message):
    path = building(tmp_path, **changes)
    with pytest.raises(MapError, match=message) as info:
        resolve_map(str(path))
    assert "depot_building.yaml" in str(info.value) and "\n" not in str(info.value)


def test_a_goal_inside_a_wall_is_refused(tmp_path):
    values_path = tmp_path / "room.pgm"
    from PIL import Image

    pixels = np.full((20, 20), 254, dtype=np.uint8)
    pixels[:, :10] = 0  # the left half is solid wall
    Image.fromarray(pixels).save(values_path)
    (tmp_path / "room.yaml").write_text(
        "image: room.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n"
    )
    path = building(tmp_path, map="room.yaml", regions=[], goals=[{"position": [0.2, 0.2], "reward": 1}], dynamics=None, avoid=None)
    with pytest.raises(MapError, match=r"goal \(0.2, 0.2\) m is in a wall"):
        resolve_map(str(path))


def test_a_bare_nav2_yaml_is_the_building_map_of_that_file_with_the_defaults_and_the_given_goal(tmp_path):
    bare = load_map(NAV2 / "depot.yaml", goal=(29.0, 10.5, 7.0))
    (tmp_path / "b.yaml").write_text(yaml.safe_dump({"map": str(NAV2 / "depot.yaml"), "goals": [{"position": [29.0, 10.5], "reward": 7}]}))
    same = load_map(tmp_path / "b.yaml")
    assert bare.tile_names == ("floor",) and bare.placement.cell_size == 0.5
    for key in ("tiles", "rewards", "kind", "closed", "starts"):
        np.testing.assert_array_equal(getattr(bare, key), getattr(same, key))
    assert bare.rewards.max() == 7.0 and (bare.rewards > 0).sum() == 1
    assert {WORLD, WALL} <= set(np.unique(bare.kind).tolist())  # occupied pixels are walls


def test_a_given_goal_replaces_a_building_map_s_goals(tmp_path):
    tile_map = load_map(building(tmp_path), goal=(20.0, 10.0, 3.0))
    assert tile_map.rewards.max() == 3.0 and (tile_map.rewards > 0).sum() == 1
    ox, oy = tile_map.placement.origin
    cell = (tile_map.shape[0] - 1 - int((10.0 - oy) // 0.5), int((20.0 - ox) // 0.5))
    assert tile_map.rewards[cell] == 3.0


@pytest.mark.parametrize(
    ("goal", "message"),
    [
        (None, "the map has no goal, and IRLD needs one: give it in map-frame metres"),
        ((100.0, 10.5, 10.0), r"goal \(100, 10.5\) m is off the map"),
    ],
)
def test_a_bare_nav2_yaml_without_a_usable_goal_says_so_in_one_sentence(goal, message):
    with pytest.raises(MapError, match=message) as info:
        resolve_map(str(NAV2 / "depot.yaml"), goal=goal)
    assert "depot.yaml" in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, MissingGoalError) == (goal is None)


def test_a_goal_in_a_wall_of_a_bare_nav2_map_is_refused():
    nav2 = load_nav2_map(NAV2 / "depot.yaml")
    tile_map = load_map(NAV2 / "depot.yaml", goal=(29.0, 10.5, 10.0))
    r, c = np.argwhere(tile_map.kind == WALL)[0]
    x = tile_map.placement.origin[0] + (c + 0.5) * 0.5
    y = tile_map.placement.origin[1] + (tile_map.shape[0] - 1 - r + 0.5) * 0.5
    assert nav2.resolution == 0.05
    with pytest.raises(MapError, match=r"m is in a wall"):
        load_map(NAV2 / "depot.yaml", goal=(x, y, 10.0))


def test_a_goal_in_metres_on_a_grid_map_is_refused():
    with pytest.raises(MapError, match="a goal in metres needs a nav2 or building map"):
        resolve_map("designed", goal=(1.0, 1.0, 10.0))


@pytest.mark.parametrize("text", ["3", "1,x", "1,2,3", "1,2:0", "nan,1", "1,2:inf"])
def test_bad_map_goals_are_one_sentence(text):
    with pytest.raises(ParameterError, match="must be x,y or x,y:reward"):
        parse_map_goal(text, reward=10.0)
    assert parse_map_goal(" 1.5,-2 ", reward=4.0) == (1.5, -2.0, 4.0) and parse_map_goal("1,2:5", reward=4.0) == (1.0, 2.0, 5.0)


def _estimate(tile_map, values: dict[str, float], unknown: tuple[str, ...] = ()):
    """An estimate-like object whose tile types make each intended move with ``values[name]`` (else stay)."""
    from types import SimpleNamespace

    K = tile_map.n_tile_types
    probs = np.zeros((K, 5, 5))
    probs[:, :, 4] = 1.0
    for name, p in values.items():
        k = tile_map.tile_names.index(name)
        for a in range(4):
            probs[k, a] = 0.0
            probs[k, a, a], probs[k, a, 4] = p, 1.0 - p
    known = np.ones((K, 5), dtype=bool)
    for name in unknown:
        known[tile_map.tile_names.index(name)] = False
    return SimpleNamespace(probs=probs, action_identifiable=known)


def _strips_building(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """A 6 m x 4 m room at 0.05 m pixels, 0.5 m person cells, floor and stairs labelled: a stairs
    block from x = 2.0 m to 3.65 m (0.15 m into a floor cell) and a 0.15 m stairs strip alone."""
    from PIL import Image

    occupancy = np.full((80, 120), 254, np.uint8)
    occupancy[[0, -1], :] = occupancy[:, [0, -1]] = 0
    Image.fromarray(occupancy).save(tmp_path / "room.pgm")
    (tmp_path / "room.yaml").write_text(
        "image: room.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n"
    )
    regions = np.full((80, 120), 200, np.uint8)
    regions[:, 40:73] = regions[:, 97:100] = 100
    Image.fromarray(regions).save(tmp_path / "regions.pgm")
    doc = {
        "map": "room.yaml",
        "cell_size": 0.5,
        "regions": [{"image": "regions.pgm", "legend": {200: "floor", 100: "stairs"}}],
        "goals": [{"position": [0.75, 2.0], "reward": 10}],
    }
    (tmp_path / "strips.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "strips.yaml", regions == 100


@pytest.mark.parametrize("where", ["strips", "depot"])
def test_no_pixel_of_the_fine_map_looks_more_capable_than_its_own_region(tmp_path, where):
    # Before, a person cell part stairs, part floor took the floor's value on every pixel: 468 of the
    # strips room's 2,808 stairs pixels (16.7 %) and 100 of the depot's 24,893 showed the floor's 8.
    if where == "strips":
        path, stairs_px = _strips_building(tmp_path)
    else:
        legend = {0: "floor", 127: "slow", 191: "stairs", 205: "floor", 254: "floor"}
        path = building(tmp_path, regions=[{"image": str(NAV2 / "depot_speed.pgm"), "legend": legend}], dynamics=None, avoid=None)
        labels, names = region_layers(load_nav2_map(NAV2 / "depot.yaml"), [(NAV2 / "depot_speed.pgm", legend)], "depot")
        stairs_px = labels == names.index("stairs")
    tm = load_map(path)
    placement = tm.placement
    free = (placement.fine.values != OCCUPIED) & (placement.fine.values != UNKNOWN)
    stairs_px &= free
    mixed = stairs_px & (placement.fine_values(tm.tiles) != tm.tile_names.index("stairs"))
    assert mixed.any(), "some stairs pixels lie in person cells of another tile type"
    floor_only = {"floor": 0.92}
    fine = placement.fine_capability(capability_grid(tm, _estimate(tm, floor_only)))
    assert (fine[stairs_px] == 100).all() and (fine[free & ~stairs_px & (placement.fine_tiles == 0)] == 8).all()
    assert (fine[placement.fine.values == OCCUPIED] == 100).all() and (fine[placement.fine.values == UNKNOWN] == -1).all()
    # unknown stays unknown: stairs not identified -> every stairs pixel -1, the floor's value on none
    fine = placement.fine_capability(capability_grid(tm, _estimate(tm, floor_only, unknown=("stairs",))))
    assert (fine[stairs_px] == -1).all() and (fine[free & ~stairs_px & (placement.fine_tiles == 0)] == 8).all()
    # floor not identified -> the floor pixels of stairs cells are -1, not the stairs' 100
    fine = placement.fine_capability(capability_grid(tm, _estimate(tm, floor_only, unknown=("floor",))))
    assert (fine[free & (placement.fine_tiles == 0)] == -1).all() and (fine[stairs_px] == 100).all()
