"""The planner's services over Fast DDS: ``~/get_capability``, ``~/evaluate_path``, ``~/get_capability_map``.

One in-process node (ED, designed map) is fed the demo's 50 simulated episodes by a
publisher node; a client node calls the services with real rclpy clients.  The tests run
in file order on that one node: before the first estimate, after the ED fit, after an MLE
fit (which leaves the pits unidentified), and bad requests throughout.
"""

from __future__ import annotations

import math

import pytest
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetMap
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_util import Listener, Spinner, call_service, call_trigger, model_probs, wait_for

from irld_msgs.srv import EvaluatePath, GetCapability
from irld_ros.core.geometry import GridGeometry
from irld_ros.ros.convert import grid_values
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.person import PersonPublisher

pytestmark = pytest.mark.ros

GEOMETRY = GridGeometry(7, 7)
PIT, LAND = (2, 2), (0, 3)
"""TileMap cells (row, col) of the designed map: one of the pit ring, one of land."""
THROUGH_THE_PITS = [(3, 0), (3, 1), (3, 2), (3, 3)]
"""From land into the pit at (3, 2) and on to the centre."""
OVER_LAND = [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)]
"""Four moves right along the top row, all land."""


@pytest.fixture(scope="module")
def world(tmp_path_factory, designed_simulation):
    tile_map, _, sim = designed_simulation
    spinner = Spinner()
    overrides = [
        Parameter("map_file", value="designed"),
        Parameter("method", value="ed"),
        Parameter("state_dir", value=str(tmp_path_factory.mktemp("state"))),
        Parameter("update_on_episode_end", value=False),
        Parameter("diagnostics_period", value=0.2),
    ]
    spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    client = spinner.node("query_client")
    yield {"spinner": spinner, "client": client, "listener": Listener(client), "sim": sim, "map": tile_map}
    spinner.close()


def points(cells: list[tuple[int, int]]) -> list[Point]:
    return [Point(x=x, y=y) for x, y in (GEOMETRY.cell_center(r, c) for r, c in cells)]


def get_capability(world, *, cells=None, pts=None, frame: str = "map") -> GetCapability.Response:
    request = GetCapability.Request(points=pts or [])
    request.header.frame_id = frame
    if cells is not None:  # as ~/capability_map indexes them: column, row along +y
        request.cell_x = [c for _, c in cells]
        request.cell_y = [GEOMETRY.height - 1 - r for r, _ in cells]
    return call_service(world["client"], GetCapability, "/estimator/get_capability", request)


def evaluate(world, cells=None, *, poses=None, frame: str = "map") -> EvaluatePath.Response:
    path = Path()
    path.header.frame_id = frame
    for p in poses if poses is not None else points(cells):
        pose = PoseStamped()
        pose.header.frame_id = frame
        pose.pose.position.x, pose.pose.position.y = p.x, p.y
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return call_service(world["client"], EvaluatePath, "/estimator/evaluate_path", EvaluatePath.Request(path=path))


def fit(world, method: str) -> None:
    """Set ``method``, ask for an update and wait for its ~/person_model."""
    client, listener = world["client"], world["listener"]
    params = AsyncParameterClient(client, "/estimator")
    assert params.wait_for_services(timeout_sec=10.0)
    future = params.set_parameters([Parameter("method", value=method)])
    wait_for(future.done, 10, "set_parameters")
    assert future.result().results[0].successful
    before = len(listener.person_model)
    assert call_trigger(client, "/estimator/update_now").success
    wait_for(
        lambda: len(listener.person_model) > before and listener.person_model[-1].method == method and listener.capability,
        120,
        f"the {method} estimate",
    )


def test_before_the_first_estimate_every_cell_and_path_is_unknown(world):
    answer = get_capability(world, pts=points([PIT, LAND]))
    assert answer.success, answer.message
    assert list(answer.value) == [-1, -1] and list(answer.known) == [False, False] and list(answer.tile_type) == ["pit", "land"]
    path = evaluate(world, OVER_LAND)
    assert path.success and not path.known and math.isnan(path.completion_probability) and math.isnan(path.expected_steps)
    assert "unknown" in path.message


def test_after_the_demo_episodes_pits_cannot_and_land_can(world):
    tile_map, sim = world["map"], world["sim"]
    person = PersonPublisher(world["client"], tile_map, GEOMETRY)
    assert person.wait_for_subscribers()
    assert person.handshake(world["listener"].heard_episode_command)
    person.publish_all(sim.transitions, pi=sim.pi)
    n = len(sim.transitions)
    wait_for(lambda: world["listener"].diag().get("accepted_transitions") == str(n), 20, f"the node to accept {n} transitions")
    fit(world, "ed")

    by_point = get_capability(world, pts=points([PIT, LAND]))
    assert by_point.success, by_point.message
    pit, land = by_point.value
    assert pit == 100 and 10 <= land <= 30, list(by_point.value)
    assert list(by_point.known) == [True, True] and list(by_point.tile_type) == ["pit", "land"]
    assert all(0 <= s <= 100 for s in by_point.std)
    assert (list(by_point.cell_x), list(by_point.cell_y)) == ([2, 3], [4, 6])
    by_cell = get_capability(world, cells=[PIT, LAND])
    assert list(by_cell.value) == list(by_point.value) and list(by_cell.std) == list(by_point.std)
    # the published map says the same for every cell
    grid = grid_values(world["listener"].capability[-1])
    every = [(r, c) for r in range(7) for c in range(7)]
    assert list(get_capability(world, cells=every).value) == [int(grid[r, c]) for r, c in every]
    world["ed"] = True


def test_a_path_through_the_pit_ring_is_near_impossible_and_over_land_about_0_8_per_step(world):
    assert world.get("ed"), "needs the ED fit of the previous test"
    probs, _, _ = model_probs(world["listener"].person_model[-1])
    pits = evaluate(world, THROUGH_THE_PITS)
    assert pits.success and pits.known, pits.message
    assert list(pits.step_action) == ["right"] * 3
    assert pits.completion_probability < 0.01 and pits.step_probability[2] < 0.01
    assert pits.expected_steps > 100

    land = evaluate(world, OVER_LAND)
    assert land.success and land.known and list(land.step_known) == [True] * 4, land.message
    assert land.completion_probability == pytest.approx(probs[0, 1, 1] ** 4, rel=1e-12)
    assert land.completion_probability == pytest.approx(0.8**4, abs=0.12)
    assert land.expected_steps == pytest.approx(4 / probs[0, 1, 1], rel=1e-12)
    assert (list(land.cell_x), list(land.cell_y)) == ([0, 1, 2, 3, 4], [6] * 5)
    # a planner's dense path (ten poses a cell) crosses the same cells
    x0, y0 = GEOMETRY.cell_center(*OVER_LAND[0])
    dense = [Point(x=x0 + i / 10, y=y0) for i in range(41)]
    again = evaluate(world, poses=dense)
    assert list(again.step_probability) == list(land.step_probability)


def test_get_capability_map_is_the_published_capability_map(world):
    assert world.get("ed")
    response = call_service(world["client"], GetMap, "/estimator/get_capability_map", GetMap.Request())
    published = world["listener"].capability[-1]
    assert response.map.header.frame_id == "map" and response.map.info.width == 7 and response.map.info.height == 7
    assert list(response.map.data) == list(published.data)
    assert response.map.header.stamp == published.header.stamp


def test_terrain_the_estimate_does_not_identify_is_unknown_not_a_number(world):
    fit(world, "mle")  # the MLE learns nothing of pits the person avoided
    model = world["listener"].person_model[-1]
    assert list(model.identifiable) == [True, False]
    answer = get_capability(world, pts=points([PIT, LAND]))
    assert list(answer.value)[0] == -1 and list(answer.known) == [False, True] and answer.std[0] == -1
    path = evaluate(world, THROUGH_THE_PITS)
    assert path.success and not path.known
    assert list(path.step_known) == [True, True, False] and math.isnan(path.step_probability[2])
    assert math.isnan(path.completion_probability) and math.isnan(path.expected_steps)
    assert "1 of them over terrain the estimate does not identify" in path.message
    assert evaluate(world, OVER_LAND).known, "land stays identified"


@pytest.mark.parametrize(
    ("call", "expected"),
    [
        (lambda w: get_capability(w, pts=points([LAND]), frame="odom"), "is in frame 'odom', the map is in 'map'"),
        (lambda w: get_capability(w, pts=[Point(x=7.5, y=0.5)]), r"point 0 at \(7.5, 0.5\) is off the map, which spans x 0 .. 7"),
        (lambda w: get_capability(w, pts=[Point(x=float("nan"), y=0.5)]), "coordinates must be finite numbers"),
        (lambda w: get_capability(w), "names no points and no cells"),
        (lambda w: get_capability(w, pts=points([LAND]), cells=[LAND]), "give points or cells, not both"),
        (lambda w: get_capability(w, cells=[(0, 9)]), r"cell 0 \(9, 6\) is off the 7 x 7 grid"),
        (lambda w: evaluate(w, []), "the path has no poses"),
        (lambda w: evaluate(w, OVER_LAND, frame="odom"), "the path is in frame 'odom'"),
        (lambda w: evaluate(w, poses=[Point(x=0.5, y=0.5), Point(x=0.5, y=-3.0)]), r"pose 1 at \(0.5, -3\) is off the map"),
        (lambda w: evaluate(w, poses=[Point(x=0.5, y=0.5), Point(x=math.inf, y=0.5)]), "coordinates must be finite numbers"),
        (lambda w: evaluate(w, [(0, 0), (1, 1)]), "not diagonal"),
    ],
)
def test_a_bad_request_gets_a_clear_error_and_the_node_keeps_answering(world, call, expected):
    import re

    response = call(world)
    assert not response.success and re.search(expected, response.message), response.message
    assert get_capability(world, pts=points([LAND])).success, "the node answers the next request"
