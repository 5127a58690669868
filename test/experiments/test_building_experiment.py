"""The shipped depot building end to end: ED on its demonstrations, the region score and the figure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from irld_ros.core.gridworld import WALL
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.nav2 import OCCUPIED, UNKNOWN
from irld_ros.experiments.building import closed_segments, main
from irld_ros.node.capability import capability_grid

ROOT = Path(__file__).resolve().parents[2]
DEPOT = ROOT / "maps" / "depot_building.yaml"


def test_the_shipped_depot_loads_with_its_regions_and_walls():
    tm = load_map(DEPOT)
    assert tm.tile_names == ("floor", "slow", "stairs") and tm.avoid == ("stairs",)
    assert tm.shape == (31, 61) and (tm.kind == WALL).any()
    assert closed_segments(tm), "the depot's thin obstacles close moves between world cells"


def test_the_fine_capability_map_keeps_the_nav2_maps_walls_and_unknown_space():
    tm = load_map(DEPOT)
    coarse = capability_grid(tm, None)
    fine = tm.placement.fine_capability(coarse)
    values = tm.placement.fine.values
    assert fine.shape == values.shape
    assert (fine[values == OCCUPIED] == 100).all() and (fine[values == UNKNOWN] == -1).all()
    free = (values != OCCUPIED) & (values != UNKNOWN)
    np.testing.assert_array_equal(fine[free], tm.placement.fine_values(coarse)[free])


def test_one_seed_scores_the_stairs_and_draws_the_figure(tmp_path, capsys):
    figure = tmp_path / "depot.png"
    assert (
        main(["--map", str(DEPOT), "--seeds", "1", "--demos", "20", "--length", "30", "--out", str(tmp_path), "--figure", str(figure)]) == 0
    )
    results = json.loads((tmp_path / "results.json").read_text())
    run = results["runs"][0]
    assert run["region"] == "stairs" and 0.0 <= run["error"] <= 1.0
    assert run["walls_kept"] and run["episodes"] == 20 and 0 <= run["episodes_beside"] <= 20
    assert len(run["start_values"]) >= 1 and np.isfinite(run["J_gap"])
    assert figure.stat().st_size > 10_000
    assert "within 0.10" in capsys.readouterr().out
