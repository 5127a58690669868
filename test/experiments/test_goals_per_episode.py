"""``irld-ros experiment --goals-per-episode``: episodes toward goals drawn from a set, pooled in one fit."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from irld_ros.core.errors import MapError, ParameterError
from irld_ros.core.tasks import GOAL_REWARD, TaskUnionMap, parse_goals
from irld_ros.experiments.tabular import ExperimentSettings, run_seed


def test_goals_parse_with_a_default_reward_and_refuse_bad_items():
    assert parse_goals("3,3; 0,3:5") == ((3, 3, GOAL_REWARD), (0, 3, 5.0))
    for bad in ("3", "3,x", "1,2,3", "-1,0", "3,3:inf"):
        with pytest.raises(ParameterError, match="must be row,col or row,col:reward"):
            parse_goals(bad)


def test_a_seed_draws_each_episodes_goal_and_scores_the_pooled_fit():
    settings = ExperimentSettings(
        map="designed", demos=12, length=10, seeds=1, methods=("ed",), goals_per_episode=parse_goals("3,3;0,3;3,0")
    )
    records, context = run_seed(settings.validate(), 0)
    tile_map, data = context["tile_map"], context["transitions"]
    assert isinstance(tile_map, TaskUnionMap) and tile_map.n_tasks == 3
    assert set(np.unique(data.task)) <= {0, 1, 2} and np.unique(data.task).size > 1
    assert context["estimates"]["ed"].pi.shape == (3 * 49, 5)
    assert records[0]["dynamics_error"]["unobserved"] is not None
    with pytest.raises(MapError, match="goal cell \\(9, 0\\) is outside the 7 x 7 map"):
        run_seed(ExperimentSettings(map="designed", demos=2, seeds=1, methods=("ed",), goals_per_episode=((9, 0, 1.0),)), 0)


def test_the_cli_runs_a_goals_per_episode_experiment(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--map", "designed", "--demos", "10", "--seeds", "1", "--methods", "ed"]
        + ["--goals-per-episode", "3,3;0,3;3,0", "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "goals per episode=3" in proc.stdout
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["goals_per_episode"] == [[3, 3, 10.0], [0, 3, 10.0], [3, 0, 10.0]]
    bad = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--goals-per-episode", "3;x", "--out", str(out)], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "goal '3' must be row,col" in bad.stderr and "Traceback" not in bad.stderr
