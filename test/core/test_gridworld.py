"""Grid worlds, the YAML map format and the generators."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.errors import MapError
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.grid_yaml import map_to_dict, parse_map, save_map
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.thesis import designed_map, random_tile_map, unreachable_map

EXAMPLE = {
    "tiles": ["LLLLL", "LPPPL", "LPLPL", "LPPPL", "LLLLL"],
    "legend": {"L": "land", "P": "pit", "M": "mud"},
    "goals": [{"cell": [2, 2], "reward": 10}],
    "starts": [[0, 0], [4, 4]],
    "wrap": True,
    "dynamics": {"land": {"slip": 0.2}, "pit": "stuck"},
}


def test_issue_example_parses():
    m = parse_map(EXAMPLE)
    assert m.shape == (5, 5)
    assert m.tile_names == ("land", "pit", "mud")
    assert m.rewards[2, 2] == 10 and m.rewards.sum() == 10
    assert m.tiles[1, 1] == 1 and m.tiles[2, 2] == 0
    assert m.starts.tolist() == [[0, 0], [4, 4]]


def test_rows_may_differ_from_columns():
    m = parse_map({"tiles": ["LLL", "LPL"], "legend": {"L": "land", "P": "pit"}, "goals": [{"cell": [0, 2], "reward": 1}]})
    assert m.shape == (2, 3) and m.n_states == 6


def test_wrap_successors_follow_the_thesis():
    m = parse_map(EXAMPLE)
    succ = successors(m)
    s = m.state_of(0, 0)
    # up from the top row wraps to the bottom row; left from column 0 wraps to the last column
    assert m.cell_of(succ[s, 0]) == (4, 0)
    assert m.cell_of(succ[s, 3]) == (0, 4)
    assert m.cell_of(succ[s, 1]) == (0, 1)
    assert m.cell_of(succ[s, 2]) == (1, 0)
    assert succ[s, 4] == s


def test_walls_turn_moves_off_the_edge_into_stay():
    m = parse_map(EXAMPLE | {"wrap": False})
    succ = successors(m)
    s = m.state_of(0, 0)
    assert succ[s, 0] == s and succ[s, 3] == s
    assert m.cell_of(succ[s, 2]) == (1, 0)


def test_yaml_round_trip(tmp_path):
    m = designed_map()
    path = tmp_path / "designed.yaml"
    save_map(m, path)
    back = load_map(path)
    np.testing.assert_array_equal(back.tiles, m.tiles)
    np.testing.assert_array_equal(back.rewards, m.rewards)
    np.testing.assert_array_equal(back.starts, m.starts)
    assert back.wrap == m.wrap and back.tile_names == m.tile_names
    assert back.dynamics_spec == m.dynamics_spec
    assert map_to_dict(back)["tiles"] == map_to_dict(m)["tiles"]


def test_designed_map_centre_is_ringed_by_pits():
    m = designed_map()
    pit = m.tile_names.index("pit")
    assert m.rewards[3, 3] == m.rewards.max() > m.rewards[0, 0] > 0
    ring = [(r, c) for r in range(2, 5) for c in range(2, 5) if (r, c) != (3, 3)]
    assert all(m.tiles[r, c] == pit for r, c in ring)
    assert all(m.tiles[r, c] != pit for r, c in m.starts)


def test_random_maps_cluster_and_keep_goals_on_connected_land():
    rng = np.random.default_rng(3)
    m = random_tile_map(rng, shape=(12, 12), clustering=0.9)
    # clustering: most pit cells have a pit neighbour
    pits = m.tiles == 1
    neighbours = sum(np.roll(pits, s, a) for s, a in [(1, 0), (-1, 0), (1, 1), (-1, 1)])
    assert np.mean(neighbours[pits] >= 1) > 0.8
    assert all(m.tiles[r, c] == 0 for r, c in m.starts)
    assert np.all(m.tiles[m.rewards > 0] == 0)


def test_unreachable_map_puts_pits_far_from_starts_and_goal():
    m = unreachable_map()
    pit_cols = np.nonzero((m.tiles == 1).any(axis=0))[0]
    goal_cols = np.nonzero(m.rewards.any(axis=0))[0]
    start_cols = [c for _, c in m.starts]
    assert pit_cols.min() - max(goal_cols.max(), max(start_cols)) >= 8
    assert not m.wrap


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"tiles": ["LLL", "LL"]}, r"ragged rows: row 1 'LL' has 2 cells, row 0 has 3"),
        ({"tiles": ["LLX", "LLL"]}, r"unknown character 'X' at row 0, column 2"),
        ({"goals": [], "rewards": None}, r"missing rewards"),
        ({"goals": [{"cell": [9, 9], "reward": 1}]}, r"goal cell \[9, 9\] is outside the 2 x 3 grid"),
        ({"rewards": [[0, 0, 0], [0, 0, 0]], "goals": []}, r"no reachable goal"),
        ({"wrap": "yes"}, r"'wrap' must be true or false, got 'yes'"),
        ({"rewards": [[0, 0], [0, 0]]}, r"'rewards' has shape \[2, 2\], the tiles have \[2, 3\]"),
        ({"dynamics": {"lava": "stuck"}}, r"names tile types \['lava'\]"),
        ({"colour": 1}, r"unknown keys \['colour'\]"),
    ],
)
def test_malformed_maps_fail_with_one_clear_message(change, message):
    data = {"tiles": ["LLL", "LPL"], "legend": {"L": "land", "P": "pit"}, "goals": [{"cell": [0, 2], "reward": 1}]}
    data.update(change)
    if data.get("rewards", 0) is None:
        del data["rewards"]
    with pytest.raises(MapError, match=message):
        parse_map(data)


def test_constant_reward_is_no_goal():
    data = {"tiles": ["LLL"], "legend": {"L": "land"}, "rewards": [[1, 1, 1]], "starts": [[0, 0]]}
    with pytest.raises(MapError, match="no reachable goal: every cell has the same reward 1"):
        parse_map(data)


def test_load_map_reports_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(MapError, match="cannot read map file"):
        load_map(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("tiles: [\n")
    with pytest.raises(MapError, match="is not valid YAML"):
        load_map(bad)


def test_a_maps_solver_structure_is_built_once_per_map_object_and_not_pickled():
    import pickle
    from dataclasses import replace

    from irld_ros.core.estimators import IRLDProblem
    from irld_ros.core.estimators.objective import state_layout
    from irld_ros.core.tasks import successor_table

    tile_map = random_tile_map(np.random.default_rng(4), shape=(9, 9))
    first, second = IRLDProblem.create(tile_map), IRLDProblem.create(tile_map)
    assert first.succ is second.succ and state_layout(first) is state_layout(second)
    assert not first.succ.flags.writeable
    np.testing.assert_array_equal(first.succ, successors(tile_map))
    copy = pickle.loads(pickle.dumps(tile_map))
    assert "_derived" not in copy.__dict__ and np.array_equal(successor_table(copy), first.succ)
    walled = replace(tile_map, wrap=False)  # a new map object: its own structure
    assert successor_table(walled) is not first.succ and np.array_equal(successor_table(walled), successors(walled))
