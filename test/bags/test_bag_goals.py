"""Goals per episode in a bag: ``irld-ros simulate --goals-per-episode`` writes each episode's
goal before it, and the bag reader gives each episode the task of that goal (the node's rule);
a map that lists several goals and no goal per episode hides each episode's goal among them."""

from __future__ import annotations

import numpy as np
import yaml

from irld_ros import cli
from irld_ros.bags import BagReader, BagWriter
from irld_ros.bags.demonstrations import METADATA_NAME, read_demonstrations, read_truth
from irld_ros.bags.estimate import bag_config, fit_demonstrations, run_bag
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.maps.grid_yaml import parse_map
from irld_ros.core.tasks import UNKNOWN_TASK, TaskUnionMap

GOALS = ((3, 3, 10.0), (0, 3, 10.0), (6, 0, 5.0))


def test_each_episode_keeps_its_goal_through_the_bag(tmp_path):
    settings = SimulationSettings(map="designed", seed=3, demos=12, goals_per_episode=GOALS)
    report = simulate_to_bag(settings, tmp_path / "goals.mcap")
    assert BagReader(report.path).topics["/goal"].message_count == 12  # one before each episode, none for the map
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


# A map that lists three goals far apart, in its corners; mud in between (-0.5 a step there).
ROWS = ["LLLLLLLL", "LLLMMLLL", "LLLMMLLL", "LLLLLLLL", "LMMLLLLL", "LMMLLLLL", "LLLLLLLL", "LLLLLLLL"]
CORNERS = ((0, 7, 10.0), (7, 7, 10.0), (7, 0, 10.0))
TRUE_BETA = 5.0


def _listed_map_file(tmp_path, *, candidate: bool = False):
    data = {
        "tiles": ROWS,
        "legend": {"L": "land", "M": "mud"},
        "wrap": False,
        "rewards": [[-0.5 if ch == "M" else 0.0 for ch in row] for row in ROWS],
        "goals": [{"cell": [r, c], "reward": w} | ({"candidate": True} if candidate else {}) for r, c, w in CORNERS],
        "starts": [[0, 0], [3, 3], [4, 5]],
        "dynamics": {"land": {"slip": 0.1}, "mud": {"slip": 0.5}},
    }
    path = tmp_path / ("candidates.yaml" if candidate else "corners.yaml")
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _beta(demos) -> float:
    return float(fit_demonstrations(demos, bag_config(demos, "ed"))[1].beta)


def test_goals_per_episode_on_a_map_listing_several_goals_reward_each_episode_its_own_goal_alone(tmp_path):
    # Before, every episode's task was all three listed goals plus its own (and the map's initial goal message
    # made a fourth, empty task): beta came out 1.08 / 1.44 / 1.04 for a true 5 (seeds 0-2); now 7.5 / 8.0 / 3.2.
    path = _listed_map_file(tmp_path)
    settings = SimulationSettings(map=str(path), seed=2, demos=40, beta=TRUE_BETA, goals_per_episode=CORNERS)
    report = simulate_to_bag(settings, tmp_path / "corners.mcap")
    demos = read_demonstrations(report.path)
    assert demos.truth.tile_map.goals == CORNERS and not demos.notes
    assert isinstance(demos.tile_map, TaskUnionMap) and demos.tile_map.n_tasks == 3 and demos.tile_map.candidate_sets == ()
    for task in demos.tile_map.task_rewards:
        assert np.count_nonzero(task > 0) == 1  # its own goal, not the other two
    truth = settings.scenario(settings.seed, CORNERS).simulation.transitions
    pairs = set(zip(demos.transitions.task.tolist(), truth.task.tolist()))
    assert len(pairs) == 3
    order = [g for _, g in sorted(pairs)]
    np.testing.assert_array_equal(demos.tile_map.task_rewards, settings.scenario(settings.seed, CORNERS).tile_map.task_rewards[order])
    assert 0.5 < _beta(demos) / TRUE_BETA < 2.0


def _without_goal_messages(src, dst, tile_map):
    """The bag ``src`` as a writer that records no goal at all would have it, its record listing ``tile_map``."""
    reader = BagReader(src)
    truth = read_truth(reader)
    truth.tile_map = tile_map.with_dynamics(truth.tile_map.dynamics_spec)
    keep = [n for n in reader.topics if n not in ("/goal", "/goal_candidates")]
    with BagWriter(dst) as bag:
        for name in keep:
            bag.add_topic(name, reader.topics[name].type, reader.topics[name].offered_qos_profiles)
        bag.add_metadata(METADATA_NAME, truth.to_record())
        for m in reader.messages(keep):
            bag.write(m.topic, m.data, log_time_ns=m.log_time_ns)
    return dst


def test_a_map_listing_several_goals_without_goals_per_episode_hides_each_goal_among_them_and_says_so(tmp_path, capsys):
    # Before, the three goals were one merged reward for every episode: beta 0.63 / 0.56 / 0.66 for a true 5; now 7.5 / 8.0 / 3.2.
    listed = _listed_map_file(tmp_path)
    report = simulate_to_bag(SimulationSettings(map=str(listed), seed=2, demos=40, beta=TRUE_BETA), tmp_path / "hidden.mcap")
    assert "/goal" not in BagReader(report.path).topics  # the person's goals are hidden: no goal message says them
    bag = _without_goal_messages(report.path, tmp_path / "bare.mcap", parse_map(yaml.safe_load(listed.read_text()), str(listed)))
    demos = read_demonstrations(bag)
    assert len(demos.notes) == 1 and "lists 3 goals" in demos.notes[0] and "candidates" in demos.notes[0]
    assert demos.tile_map.n_tasks == 3 and demos.tile_map.candidate_sets == ((0, 1, 2),)
    assert set(demos.transitions.task.tolist()) == {UNKNOWN_TASK}
    assert 0.5 < _beta(demos) / TRUE_BETA < 2.0
    result = run_bag(bag).result
    assert result["warnings"] == demos.notes and result["goal_posterior"]["share_true_goal_at_least_0.9"] > 0.8
    assert cli.main(["estimate", str(bag)]) == 0
    assert capsys.readouterr().err == f"warning: {demos.notes[0]}\n"  # the one line irld-ros estimate prints


def test_a_map_of_candidate_goals_writes_them_as_goal_candidates_and_no_goal_at_cell_0_0(tmp_path):
    report = simulate_to_bag(SimulationSettings(map=str(_listed_map_file(tmp_path, candidate=True)), seed=1, demos=6), tmp_path / "c.mcap")
    reader = BagReader(report.path)
    assert "/goal" not in reader.topics and reader.topics["/goal_candidates"].message_count == 1
    (msg,) = [m.msg for m in reader.messages(["/goal_candidates"], decode=True)]
    cells = [report.tile_map.candidates[i][:2] for i in range(3)]
    assert [demos_cell(p) for p in msg.poses] == cells
    demos = read_demonstrations(report.path)
    assert demos.tile_map.n_tasks == 3 and demos.tile_map.candidate_sets == ((0, 1, 2),) and not demos.notes  # no fourth, empty task
    assert set(demos.transitions.task.tolist()) == {UNKNOWN_TASK}


def demos_cell(pose) -> tuple[int, int]:
    """The (row, col) of a pose on the 8 x 8 map with 1 m cells (its bottom-left corner at the origin)."""
    return (7 - int(pose.position.y), int(pose.position.x))
