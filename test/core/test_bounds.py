"""Every user input has a size bound, checked before any per-cell work, and what exceeds
it is refused with one sentence naming the value and the bound (irld_ros.core.bounds)."""

from __future__ import annotations

import re
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml

from irld_ros.core import bounds
from irld_ros.core.errors import BagError, MapError, ParameterError
from irld_ros.core.geometry import GridGeometry, action_of_velocity
from irld_ros.core.maps.checks import build_map
from irld_ros.core.maps.grid_yaml import map_to_dict, parse_map, save_map
from irld_ros.core.maps.load import load_map
from irld_ros.core.scenarios import resolve_map

SMALL = {"tiles": ["LLL", "LPL"], "legend": {"L": "land", "P": "pit"}, "goals": [{"cell": [0, 2], "reward": 1}]}


def billion_laughs(key: str, depth: int = 9) -> str:
    """The 393-byte kind of YAML whose aliases, nested ``depth`` deep, expand to 10**depth nodes."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, depth):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + f"\n{key}: *a{depth - 1}\nlegend: {{x: land}}\n"


@pytest.mark.parametrize("key", ["tiles", "rewards"])
def test_billion_laughs_map_file_is_refused_before_it_is_built(tmp_path, key):
    path = tmp_path / "laughs.yaml"
    path.write_text(billion_laughs(key))
    assert path.stat().st_size < 600
    tracemalloc.start()
    try:
        with pytest.raises(MapError, match=rf"YAML aliases expand to more than the bound of {bounds.MAX_YAML_ALIAS_NODES} nodes"):
            load_map(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2**20


def test_a_few_aliases_are_still_accepted(tmp_path):
    path = tmp_path / "aliases.yaml"
    path.write_text(
        "tiles: [LLL, LPL]\nlegend: {L: land, P: pit}\ngoals: [{cell: [0, 2], reward: 1}]\n"
        "dynamics: {land: &spec {slip: 0.2}, pit: *spec}\n"
    )
    assert load_map(path).dynamics_spec == {"land": {"slip": 0.2}, "pit": {"slip": 0.2}}


def test_yaml_that_contains_itself_is_refused():
    with pytest.raises(MapError, match=r"alias \*a refers to a node that contains it"):
        bounds.load_yaml("tiles: &a [*a]\n", "map.yaml", MapError)


def test_deep_yaml_nesting_is_refused():
    text = "tiles: " + "[" * 5000 + "]" * 5000 + "\n"
    with pytest.raises(MapError, match=rf"nested deeper than the bound of {bounds.MAX_YAML_DEPTH} levels"):
        bounds.load_yaml(text, "map.yaml", MapError)


def test_yaml_node_bound(monkeypatch):
    monkeypatch.setattr(bounds, "MAX_YAML_NODES", 100)
    with pytest.raises(BagError, match="metadata.yaml: YAML has more than the bound of 100 nodes"):
        bounds.load_yaml(yaml.safe_dump(list(range(200))), "metadata.yaml", BagError)
    assert bounds.load_yaml(yaml.safe_dump(list(range(50))), "metadata.yaml", BagError) == list(range(50))


def test_yaml_byte_bound(tmp_path, monkeypatch):
    monkeypatch.setattr(bounds, "MAX_YAML_BYTES", 1000)
    path = tmp_path / "big.yaml"
    path.write_text("name: " + "x" * 2000 + "\n")
    with pytest.raises(MapError, match=r"map file '.*big.yaml' is larger than the bound of 1000 bytes"):
        load_map(path)


def test_map_with_more_cells_than_the_bound_is_refused_before_per_cell_work():
    side = 2001
    rows = ["L" * side] * side  # one string object: the check must not look at the cells
    with pytest.raises(MapError, match=rf"'tiles' has 2001 x 2001 = 4004001 cells, more than the bound of {bounds.MAX_CELLS}"):
        parse_map(SMALL | {"tiles": rows})
    with pytest.raises(MapError, match="more than the bound"):
        build_map(np.zeros((1, bounds.MAX_CELLS + 1), dtype=np.int64), ["land"], np.zeros((1, bounds.MAX_CELLS + 1)))


@pytest.mark.slow
def test_map_at_the_cell_bound_loads_and_round_trips(tmp_path):
    side = int(bounds.MAX_CELLS**0.5)
    rng = np.random.default_rng(0)
    rows = ["".join(r) for r in np.where(rng.random((side, side)) < 0.2, "P", "L")]
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump(SMALL | {"tiles": rows, "name": "big"}, width=10**9))
    m = load_map(path)
    assert m.shape == (side, side) and m.n_states == bounds.MAX_CELLS
    assert (m.tiles[:3] == 1).tolist() == [[ch == "P" for ch in r] for r in rows[:3]]
    assert len(m.starts) == side * side - 1  # every cell but the goal
    assert "starts" not in map_to_dict(m)  # the default starts are not written out cell by cell
    save_map(m, tmp_path / "back.yaml")
    back = load_map(tmp_path / "back.yaml")
    np.testing.assert_array_equal(back.tiles, m.tiles)
    np.testing.assert_array_equal(back.starts, m.starts)


def test_too_many_tile_types_are_refused():
    legend = {chr(0x4E00 + i): f"t{i}" for i in range(bounds.MAX_TILE_TYPES + 1)}
    with pytest.raises(MapError, match=rf"'legend' has 257 entries, more than the bound of {bounds.MAX_TILE_TYPES} tile types"):
        parse_map(SMALL | {"legend": legend})


def test_long_names_are_refused_and_not_echoed_in_full():
    long = "n" * 50_000_000
    with pytest.raises(
        MapError, match=rf"map name 'nnn.*' \(50000000 characters\) is longer than the bound of {bounds.MAX_NAME_CHARS}"
    ) as err:
        parse_map(SMALL | {"name": long})
    assert len(str(err.value)) < 400
    with pytest.raises(MapError, match="tile-type name 'lll.*' .* is longer than the bound") as err:
        parse_map(SMALL | {"legend": {"L": "l" * 10_000, "P": "pit"}})
    assert len(str(err.value)) < 400
    with pytest.raises(MapError, match="contains a comma"):
        parse_map(SMALL | {"legend": {"L": "land,rock", "P": "pit"}})


def test_errors_echo_bounded_values():
    with pytest.raises(MapError) as err:
        parse_map(SMALL | {"tiles": [["L"] * 1_000_000]})
    assert "'tiles' must be a non-empty list of non-empty strings" in str(err.value) and len(str(err.value)) < 400
    with pytest.raises(MapError) as err:
        resolve_map("x" * 1_000_000)
    assert len(str(err.value)) < 400
    assert bounds.shorten("abc") == "abc"
    assert bounds.shorten("a" * 1000).endswith("... (1000 characters)") and len(bounds.shorten("a" * 1000)) < 200


def test_map_file_that_is_not_utf8_is_one_sentence(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: caf\xe9\ntiles: [LLL]\nlegend: {L: land}\nrewards: [[0, 0, 1]]\n")
    with pytest.raises(MapError, match=r"map file '.*latin1.yaml' is not UTF-8 text \(byte 0xe9 at offset 9\)"):
        load_map(path)


def test_cli_with_a_non_utf8_map_file_prints_one_sentence(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: caf\xe9\n")
    out = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--map", str(path), "--seeds", "1", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 2 and "is not UTF-8 text" in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize(
    ("vx", "vy"),
    [(1.7e308, 0.0), (1.7e308, 1.7e308), (bounds.MAX_SPEED * 1.01, 0.0), (float("nan"), 0.0), (0.0, float("-inf"))],
)
def test_absurd_or_non_finite_velocities_are_no_action(vx, vy):
    assert action_of_velocity(vx, vy, stay_speed=0.1) is None


def test_velocities_up_to_the_bound_are_actions():
    assert action_of_velocity(0.0, bounds.MAX_SPEED, stay_speed=0.1) == 0
    assert action_of_velocity(-1.0, 0.0, stay_speed=0.1) == 3
    assert action_of_velocity(0.01, 0.0, stay_speed=0.1) == 4


@pytest.mark.parametrize("origin", [float("nan"), float("inf"), "0"])
def test_geometry_needs_a_finite_origin(origin):
    with pytest.raises(ParameterError, match="map origin_x must be a finite number"):
        GridGeometry(3, 3, origin_x=origin)


def test_points_whose_cell_overflows_are_off_the_grid():
    g = GridGeometry(3, 3, resolution=1e-300)
    assert g.cell_of(1e300, 0.0) is None and g.cell_of(0.0, 0.0) == (2, 0)


def test_docs_list_every_bound_with_its_value():
    text = (Path(__file__).resolve().parents[2] / "docs" / "interfaces.md").read_text()
    rows = dict(re.findall(r"^\| `(MAX_[A-Z_]+)` \| ([0-9.]+) \|", text, flags=re.M))
    constants = {name: value for name, value in vars(bounds).items() if name.startswith("MAX_")}
    assert set(rows) == set(constants)
    assert all(float(rows[name]) == value for name, value in constants.items()), rows
