"""``irld-ros simulate`` on a building map: the bag's poses lie in the building's map frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from irld_ros.bags import BagReader
from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.cli import main as cli_main
from irld_ros.core.errors import ParameterError
from irld_ros.core.geometry import GridGeometry, map_geometry
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.thesis import designed_map

ROOT = Path(__file__).resolve().parents[2]
BUILDING = ROOT / "maps" / "depot_building.yaml"


@pytest.fixture(scope="module")
def depot_bag(tmp_path_factory):
    """The depot building simulated to a bag (8 episodes of 30 steps, seed 1) and its report."""
    path = tmp_path_factory.mktemp("building") / "depot.mcap"
    report = simulate_to_bag(SimulationSettings(map=str(BUILDING), seed=1, demos=8, length=30), path)
    return path, report


def _same(a, b):
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("s", "a", "s_next", "episode"))


def test_a_building_map_lies_where_its_nav2_map_does():
    tile_map = load_map(BUILDING)
    p = tile_map.placement
    got = map_geometry(tile_map, resolution=3.0, origin_x=7.0, origin_y=-2.0, frame_id="depot")
    assert got == GridGeometry(*tile_map.shape, resolution=p.cell_size, origin_x=p.origin[0], origin_y=p.origin[1], frame_id="depot")
    assert map_geometry(designed_map(), resolution=3.0, origin_x=7.0, origin_y=-2.0) == GridGeometry(7, 7, 3.0, 7.0, -2.0)


def test_simulated_building_poses_are_in_the_map_frame_and_read_back_as_the_simulation(depot_bag):
    path, report = depot_bag
    tile_map = load_map(BUILDING)
    fine = tile_map.placement.fine
    Hf, Wf = fine.shape
    x0, y0 = fine.origin[:2]
    xs, ys = [], []
    for m in BagReader(path).messages(["/human/pose"], decode=True):
        xs.append(m.msg.pose.position.x)
        ys.append(m.msg.pose.position.y)
    xs, ys = np.array(xs), np.array(ys)
    assert len(xs) == 8 * 31
    # inside the nav2 map's metric extent (its origin is not 0, so 1 m cells at 0 would not be)
    assert (xs > x0).all() and (xs < x0 + Wf * fine.resolution).all()
    assert (ys > y0).all() and (ys < y0 + Hf * fine.resolution).all()
    # each pose is the centre of a world cell of the person grid
    geometry = map_geometry(tile_map, frame_id="map")
    cells = [geometry.cell_of(x, y) for x, y in zip(xs, ys)]
    assert all(c is not None and tile_map.in_world[c] for c in cells)

    demos = read_demonstrations(path, tile_map=tile_map)
    assert demos.geometry == geometry
    assert _same(demos.transitions, report.simulation.transitions)
    assert len(demos.transitions) == 8 * 30


def test_estimate_with_the_building_map_reads_the_simulated_transitions(depot_bag, tmp_path, capsys):
    path, _ = depot_bag
    out = tmp_path / "result.json"
    assert cli_main(["estimate", str(path), "--map", str(BUILDING), "--method", "mle", "--out", str(out)]) == 0
    assert f"{8 * 30} transitions in 8 episodes" in capsys.readouterr().out


def test_a_resolution_that_contradicts_the_building_cell_size_is_refused(tmp_path, capsys):
    with pytest.raises(ParameterError, match="resolution 1 m contradicts the building map's cell_size 0.5 m"):
        simulate_to_bag(SimulationSettings(map=str(BUILDING), demos=2, resolution=1.0), tmp_path / "a.mcap")
    code = cli_main(["simulate", "--map", str(BUILDING), "--demos", "2", "--resolution", "0.25", "--out", str(tmp_path / "b.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cell_size 0.5 m" in err[0]
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()


NAV2 = ROOT / "test" / "fixtures" / "nav2"


def test_a_bare_nav2_map_needs_goal_and_then_simulates_and_estimates(tmp_path, capsys):
    depot, out = str(NAV2 / "depot.yaml"), tmp_path / "nav2.mcap"
    assert cli_main(["simulate", "--map", depot, "--demos", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the map has no goal" in err[0] and "--goal X,Y" in err[0]
    assert cli_main(["simulate", "--map", depot, "--goal", "100,10", "--demos", "2", "--out", str(out)]) == 2
    assert "goal (100, 10) m is off the map" in capsys.readouterr().err
    args = ["--map", depot, "--goal", "29,10.5", "--slip", "floor=0.1", "--demos", "4", "--length", "20"]
    assert cli_main(["simulate", *args, "--out", str(out)]) == 0
    demos = read_demonstrations(out, tile_map=load_map(NAV2 / "depot.yaml", goal=(29.0, 10.5, 10.0)))
    assert len(demos.transitions) == 4 * 20 and demos.geometry.resolution == 0.5
    capsys.readouterr()
    assert cli_main(["estimate", str(out), "--map", depot, "--goal", "29,10.5", "--method", "mle"]) == 0
    assert "80 transitions in 4 episodes" in capsys.readouterr().out
    assert cli_main(["experiment", *args, "--seeds", "1", "--methods", "mle", "--no-figures", "--quiet", "--out", str(tmp_path / "e")]) == 0
