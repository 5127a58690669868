"""Which tile types the simulated person never enters, and which ones --slip sets: the map says."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.demos import avoided_tile_types
from irld_ros.core.dynamics import parse_slip, slip_table, stuck_table, true_dynamics
from irld_ros.core.errors import MapError, ParameterError
from irld_ros.core.maps.grid_yaml import map_to_dict, parse_map, save_map
from irld_ros.core.maps.load import load_map
from irld_ros.core.scenarios import PersonModel

ROOM = {
    "tiles": ["LLLLSS", "LLLLSS", "LLGLSS", "LLLLSS"],
    "legend": {"L": "land", "S": "stairs", "G": "goal"},
    "goals": [{"cell": [2, 2], "reward": 10}],
    "wrap": False,
    "dynamics": {"land": {"slip": 0.1}, "stairs": {"slip": 0.3}, "goal": {"slip": 0.1}},
}


def test_a_map_names_the_tile_types_the_person_avoids_and_keeps_them_on_a_round_trip(tmp_path):
    tile_map = parse_map(ROOM | {"avoid": ["stairs"]})
    assert tile_map.avoid == ("stairs",)
    save_map(tile_map, tmp_path / "room.yaml")
    assert load_map(tmp_path / "room.yaml").avoid == ("stairs",)
    assert "avoid" not in map_to_dict(parse_map(ROOM))


@pytest.mark.parametrize(
    ("avoid", "match"),
    [(["mud"], "'avoid' names tile types \\['mud'\\] that are not in the legend"), ("stairs", "'avoid' must be a list of tile-type names")],
)
def test_an_avoid_list_that_does_not_fit_the_map_is_one_sentence(avoid, match):
    with pytest.raises(MapError, match=match):
        parse_map(ROOM | {"avoid": avoid})


def test_without_an_avoid_list_the_stuck_tile_types_are_avoided_whatever_their_name():
    tile_map = parse_map(ROOM | {"dynamics": {"land": {"slip": 0.1}, "stairs": "stuck", "goal": {"slip": 0.1}}})
    assert avoided_tile_types(tile_map, true_dynamics(tile_map)) == ("stairs",)
    passable = parse_map(ROOM)
    assert avoided_tile_types(passable, true_dynamics(passable)) == ()
    assert avoided_tile_types(passable.__class__(**{**passable.__dict__, "avoid": ()}), true_dynamics(passable)) == ()


def stair_visits(path, avoid: list[str] | None) -> tuple[int, int]:
    """Transitions that touch stairs, and episodes redrawn, of a low-beta person on ROOM."""
    extra = {} if avoid is None else {"avoid": avoid}
    save_map(parse_map(ROOM | extra | {"starts": [[0, 3], [3, 3]]}), path)
    scenario = PersonModel(map=str(path), demos=20, length=10, beta=0.5).scenario(0)
    stairs = scenario.tile_map.tile_names.index("stairs")
    data = scenario.simulation.transitions
    tiles = scenario.tile_map.tile_of_state
    return int(np.sum((tiles[data.s] == stairs) | (tiles[data.s_next] == stairs))), scenario.simulation.rejected_episodes


def test_the_simulated_person_never_enters_an_avoided_passable_type(tmp_path):
    visits, rejected = stair_visits(tmp_path / "room.yaml", ["stairs"])
    assert visits == 0 and rejected > 0
    visits, rejected = stair_visits(tmp_path / "room.yaml", None)
    assert visits > 0 and rejected == 0


def test_slip_is_a_number_or_tile_slip_pairs():
    assert parse_slip("0.3") == 0.3
    assert parse_slip("land=0.1, stairs=0.5") == {"land": 0.1, "stairs": 0.5}
    for bad, match in [("x", "slip must be a probability"), ("land=2", "'land'"), ("land", "slip must be"), ("=0.2", "must be tile=slip")]:
        with pytest.raises(ParameterError, match=match):
            parse_slip(bad)


def test_a_slip_per_tile_type_sets_exactly_those_types():
    tile_map = parse_map(ROOM)
    probs = true_dynamics(tile_map, slip={"stairs": 0.6})
    names = tile_map.tile_names
    np.testing.assert_allclose(probs[names.index("stairs")], slip_table(0.6))
    np.testing.assert_allclose(probs[names.index("land")], slip_table(0.1))
    every = true_dynamics(tile_map, slip=0.6)
    assert all(np.allclose(every[k], slip_table(0.6)) for k in range(len(names)))
    pits = parse_map({**ROOM, "dynamics": {"land": {"slip": 0.1}, "stairs": "stuck", "goal": {"slip": 0.1}}})
    np.testing.assert_allclose(true_dynamics(pits, slip={"stairs": 0.2})[names.index("stairs")], slip_table(0.2))
    np.testing.assert_allclose(true_dynamics(pits, slip=0.2)[names.index("stairs")], stuck_table())
    with pytest.raises(MapError, match="slip names tile types \\['mud'\\]"):
        true_dynamics(tile_map, slip={"mud": 0.2})
