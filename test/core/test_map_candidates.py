"""Candidate goals in map files: goals marked ``candidate: true`` (grid and building YAML),
their task union, and bags read with every episode's goal hidden among them."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from irld_ros.core.errors import MapError
from irld_ros.core.maps.building import load_building_map
from irld_ros.core.maps.grid_yaml import map_to_dict, parse_map
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.tasks import UNKNOWN_TASK, candidate_union, goal_task_rewards, goals_as_candidates, several_goals_note

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
CELLS = [(3, 3), (0, 3), (3, 0)]


def _candidate_map_data() -> dict:
    data = map_to_dict(designed_map())
    data.pop("rewards", None)
    data.pop("goals", None)
    data["goals"] = [{"cell": list(c), "reward": 10, "candidate": True} for c in CELLS]
    return data


def test_candidate_goals_are_kept_apart_from_the_rewards_and_round_trip():
    m = parse_map(_candidate_map_data(), "cand.yaml")
    assert m.candidates == tuple((r, c, 10.0) for r, c in CELLS) and not m.rewards.any()
    assert parse_map(map_to_dict(m), "again.yaml").candidates == m.candidates
    union = candidate_union(m)
    assert union.n_tasks == 3 and union.candidate_sets == ((0, 1, 2),)
    for g, (r, c) in enumerate(CELLS):
        assert union.task_rewards[g, r * 7 + c] == 10.0 and union.task_rewards[g].sum() == 10.0
    bad = _candidate_map_data()
    bad["goals"][0]["candidate"] = "yes"
    with pytest.raises(MapError, match="goal 'candidate' must be true or false, got 'yes'"):
        parse_map(bad, "bad.yaml")
    with pytest.raises(MapError, match="has no candidate goals"):
        candidate_union(designed_map())


def test_a_building_map_takes_candidate_goals_in_metres(tmp_path):
    data = yaml.safe_load((ROOT / "maps" / "depot_building.yaml").read_text())
    data["map"] = str(ROOT / "maps" / data["map"])
    for region in data["regions"]:
        region["image"] = str(ROOT / "maps" / region["image"])
    data["goals"] = [
        {"position": [29.0, 10.5], "reward": 10, "candidate": True},
        {"position": [12.0, 10.5], "reward": 10, "candidate": True},
    ]
    path = tmp_path / "candidates.yaml"
    path.write_text(yaml.safe_dump(data))
    m = load_building_map(path)
    assert len(m.candidates) == 2 and not m.rewards.any()
    assert candidate_union(m).n_tasks == 2


def test_a_bag_on_a_candidate_map_hides_every_goal_and_reports_its_posterior(tmp_path):
    from irld_ros.bags.demonstrations import read_demonstrations
    from irld_ros.bags.estimate import run_bag
    from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag

    path = tmp_path / "cand.yaml"
    path.write_text(yaml.safe_dump(_candidate_map_data(), sort_keys=False))
    bag = simulate_to_bag(SimulationSettings(map=str(path), seed=0, demos=20, length=15), tmp_path / "cand.mcap").path
    demos = read_demonstrations(bag)
    assert set(demos.transitions.task.tolist()) == {UNKNOWN_TASK} and demos.tile_map.candidate_sets == ((0, 1, 2),)
    report = run_bag(bag).result["goal_posterior"]
    assert len(report["episodes"]) == 20 and np.allclose(np.sum(report["posterior"], axis=1), 1.0)
    assert report["share_true_goal_at_least_0.9"] >= 0.9


def _listed(n_goals: int) -> dict:
    data = _candidate_map_data()
    data["goals"] = [{"cell": list(c), "reward": 10} for c in CELLS[:n_goals]]
    return data


def test_a_map_listing_several_goals_keeps_them_apart_and_an_episode_goal_replaces_them():
    m = parse_map(_listed(3), "listed.yaml")
    assert m.goals == tuple((r, c, 10.0) for r, c in CELLS) and np.count_nonzero(m.rewards) == 3  # the map's reward: all three
    assert parse_map(map_to_dict(m), "again.yaml").goals == m.goals and np.array_equal(parse_map(map_to_dict(m), "a").rewards, m.rewards)
    task = goal_task_rewards(m, [(*CELLS[1], 5.0)])[0]  # an episode's own goal, in place of the three
    assert np.flatnonzero(task).tolist() == [m.state_of(*CELLS[1])] and task.max() == 5.0
    hidden = goals_as_candidates(m)
    assert hidden.candidates == m.goals and hidden.goals == () and not hidden.rewards.any()
    assert candidate_union(hidden).candidate_sets == ((0, 1, 2),) and "lists 3 goals" in several_goals_note(m)


def test_a_map_with_one_goal_is_its_goal():
    m = parse_map(_listed(1), "one.yaml")
    assert goals_as_candidates(m) is m and several_goals_note(m) == ""
    np.testing.assert_array_equal(goal_task_rewards(m, [(*CELLS[0], 10.0)])[0], m.reward_of_state)
