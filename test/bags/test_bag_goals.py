"""Goals per episode in a bag: ``irld-ros simulate --goals-per-episode`` writes each episode's
goal before it, and the bag reader gives each episode the task of that goal (the node's rule)."""

from __future__ import annotations

import numpy as np

from irld_ros.bags import BagReader
from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.estimate import bag_config, fit_demonstrations
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.tasks import TaskUnionMap

GOALS = ((3, 3, 10.0), (0, 3, 10.0), (6, 0, 5.0))


def test_each_episode_keeps_its_goal_through_the_bag(tmp_path):
    settings = SimulationSettings(map="designed", seed=3, demos=12, goals_per_episode=GOALS)
    report = simulate_to_bag(settings, tmp_path / "goals.mcap")
    assert BagReader(report.path).topics["/goal"].message_count == 1 + 12  # the map's, then one per episode
    demos = read_demonstrations(report.path)
    truth = settings.scenario(settings.seed, GOALS).simulation.transitions
    for k in ("s", "a", "s_next", "episode"):
        np.testing.assert_array_equal(getattr(demos.transitions, k), getattr(truth, k))
    # tasks are numbered by first appearance; they map one to one onto the simulator's goals
    pairs = set(zip(demos.transitions.task.tolist(), truth.task.tolist()))
    assert len(pairs) == len({t for t, _ in pairs}) == len({g for _, g in pairs}) == 3
    assert isinstance(demos.tile_map, TaskUnionMap) and demos.tile_map.n_tasks == 3
    order = [g for _, g in sorted(pairs)]
    scenario_map = settings.scenario(settings.seed, GOALS).tile_map
    np.testing.assert_array_equal(demos.tile_map.task_rewards, scenario_map.task_rewards[order])
    # the same fit as on the simulator's own transitions
    est = fit_demonstrations(demos, bag_config(demos, "mle"))[1]
    ref = make_estimator("mle").fit(IRLDProblem.create(scenario_map, bag_config(demos, "mle")), truth)
    np.testing.assert_allclose(est.probs, ref.probs, rtol=0, atol=1e-9)


def test_a_bag_with_one_goal_reads_as_before(tmp_path):
    report = simulate_to_bag(SimulationSettings(map="designed", seed=3, demos=4), tmp_path / "one.mcap")
    demos = read_demonstrations(report.path)
    assert not isinstance(demos.tile_map, TaskUnionMap) and set(demos.transitions.task.tolist()) == {0}
