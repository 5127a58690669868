"""End to end over Fast DDS: a simulated person -> the estimator node -> its outputs.

One in-process node (ED, Laplace uncertainty, designed map) is fed 50 simulated episodes
by a publisher node; both talk through real rclpy publishers and subscriptions.  The
tests run in file order on that one node.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, QoSProfile
from ros_util import Listener, Spinner, call_trigger, model_probs, wait_for

from irld_ros import interfaces as I
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import Transitions
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.load import load_map
from irld_ros.node.persistence import MAGIC, decode_records
from irld_ros.node.person_model import FIELDS
from irld_ros.ros.convert import fields_of_person_model, grid_values
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.lifecycle_node import LifecycleEstimatorNode
from irld_ros.ros.person import PersonPublisher

pytestmark = pytest.mark.ros

PIT_RING = [(r, c) for r in (2, 3, 4) for c in (2, 3, 4) if (r, c) != (3, 3)]


def _offline_fit_process(data: Transitions, config: EstimatorConfig, out: Path) -> subprocess.Popen:
    """The offline estimator on the same transitions, in a process of its own (runs beside the node)."""
    np.savez(out / "data.npz", s=data.s, a=data.a, s_next=data.s_next, episode=data.episode)
    code = (
        "import json, sys, numpy as np\n"
        "from irld_ros.core.config import EstimatorConfig\n"
        "from irld_ros.core.demos import Transitions\n"
        "from irld_ros.core.estimators import IRLDProblem, make_estimator\n"
        "from irld_ros.core.maps.thesis import designed_map\n"
        f"d = np.load({str(out / 'data.npz')!r})\n"
        f"cfg = EstimatorConfig(**json.loads({json.dumps(config.to_dict())!r}))\n"
        "e = make_estimator(cfg.method).fit(IRLDProblem.create(designed_map(), cfg), Transitions(d['s'], d['a'], d['s_next'], d['episode']))\n"
        f"np.savez({str(out / 'offline.npz')!r}, probs=e.probs, prob_std=e.prob_std)\n"
    )
    return subprocess.Popen([sys.executable, "-c", code])


@pytest.fixture(scope="module")
def world(tmp_path_factory, designed_simulation):
    """The spinner, the node (ED on the designed map), a client node and its listener."""
    state = tmp_path_factory.mktemp("state")
    tile_map, _, sim = designed_simulation
    spinner = Spinner()
    overrides = [
        Parameter("map_file", value="designed"),
        Parameter("method", value="ed"),
        Parameter("state_dir", value=str(state)),
        Parameter("update_on_episode_end", value=False),
        Parameter("diagnostics_period", value=0.2),
    ]
    node = spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    client = spinner.node("test_client")
    listener = Listener(client)
    yield {"spinner": spinner, "node": node, "client": client, "listener": listener, "sim": sim, "map": tile_map, "state": state}
    spinner.close()


def publish_story(world) -> None:
    """Publish the 50 episodes once per module and wait until the node accepted them all."""
    if world.get("published"):
        return
    client, listener, sim = world["client"], world["listener"], world["sim"]
    person = PersonPublisher(client, world["map"], GridGeometry(7, 7))
    assert person.wait_for_subscribers(), "the node's subscriptions were not discovered"
    assert person.handshake(listener.heard_episode_command), "the node never heard us"
    person.publish_all(sim.transitions, pi=sim.pi)
    n = len(sim.transitions)
    wait_for(lambda: listener.diag().get("accepted_transitions") == str(n), 20, f"the node to accept all {n} transitions")
    world["published"] = True


def request_update(world, what: str) -> None:
    """update_now, then wait for the estimate it publishes (counted in diagnostics)."""
    listener = world["listener"]
    before, updates = len(listener.person_model), int(listener.diag().get("updates", "0"))
    response = call_trigger(world["client"], "/estimator/update_now")
    assert response.success, response.message
    wait_for(
        lambda: len(listener.person_model) > before and len(listener.capability) > 0 and listener.diag().get("updates") == str(updates + 1),
        120,
        what,
    )
    world["estimated"] = True


def estimated(world) -> None:
    """The story's precondition for the tests after the first: data published and estimated."""
    publish_story(world)
    if not world.get("estimated"):
        request_update(world, "the first estimate")


def test_end_to_end_capability_matches_offline_estimator(world, tmp_path):
    listener, sim = world["listener"], world["sim"]
    publish_story(world)
    assert listener.diag()["episodes"] == "50"

    offline = _offline_fit_process(sim.transitions, EstimatorConfig(method="ed"), tmp_path)
    request_update(world, "the first estimate")
    assert offline.wait(timeout=120) == 0

    grid = grid_values(listener.capability[-1])
    assert grid.shape == (7, 7)
    pits = [grid[c] for c in PIT_RING]
    land = [grid[r, c] for r in range(7) for c in range(7) if (r, c) not in PIT_RING]
    assert min(pits) >= 80, f"pit ring must be marked incapable, got {pits}"
    assert max(land) <= 40 and min(land) >= 0, f"land must be marked capable, got {sorted(set(land))}"

    probs, std, names = model_probs(listener.person_model[-1])
    assert names == ("land", "pit")
    ref = np.load(tmp_path / "offline.npz")
    np.testing.assert_allclose(probs, ref["probs"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(std, ref["prob_std"], rtol=0, atol=1e-9)
    diag = listener.diag()
    assert diag["converged"] in ("true", "false") and float(diag["log_likelihood.total"]) < 0
    assert diag["identifiable.pit"] == "true"
    markers = listener.markers[-1].markers
    assert len(markers) == 1 and len(markers[0].points) == 49 and markers[0].header.frame_id == "map"
    # the uncertainty of every published value, on the same grid: -1 exactly where the value is
    wait_for(
        lambda: listener.capability_std and listener.capability_std[-1].header.stamp == listener.capability[-1].header.stamp,
        10,
        "~/capability_std",
    )
    std_grid = grid_values(listener.capability_std[-1])
    assert ((std_grid == -1) == (grid == -1)).all()
    sd = ref["prob_std"]
    moves = np.arange(4)
    expected = np.clip(np.rint(100 * np.sqrt((sd[:, moves, moves] ** 2).sum(axis=1)) / 4), 0, 100)
    tile = np.array([[1 if (r, c) in PIT_RING else 0 for c in range(7)] for r in range(7)])
    assert (std_grid == np.where(grid == -1, -1, expected[tile])).all()


def test_late_joiner_receives_the_estimate(world):
    estimated(world)
    spinner, listener = world["spinner"], world["listener"]
    late = Listener(spinner.node("late_joiner"))
    wait_for(lambda: late.person_model and late.capability, 10, "the latched estimate at a late subscriber")
    assert fields_of_person_model(late.person_model[0]) == fields_of_person_model(listener.person_model[-1])
    assert late.capability[0].data == listener.capability[-1].data
    assert late.capability[0].header.frame_id == "map" and late.capability[0].info.width == 7


def test_parameter_client_sets_valid_and_rejects_invalid(world):
    estimated(world)
    client, listener, node, sim = world["client"], world["listener"], world["node"], world["sim"]
    params = AsyncParameterClient(client, "/estimator")
    assert params.wait_for_services(timeout_sec=10.0)

    def set_(*ps: Parameter):
        future = params.set_parameters(list(ps))
        wait_for(future.done, 10, "set_parameters")
        return future.result().results

    future = params.describe_parameters(["gamma", "max_iter", "map_file"])
    wait_for(future.done, 10, "describe_parameters")
    gamma, max_iter, map_file = future.result().descriptors
    assert "discount gamma" in gamma.description and gamma.floating_point_range[0].to_value == 1.0
    assert max_iter.integer_range[0].from_value == 1
    assert map_file.read_only and not gamma.read_only

    bad = set_(Parameter("gamma", value=1.5))[0]  # outside the descriptor's range (rclpy's check)
    assert not bad.successful and "gamma" in bad.reason and "1.5" in bad.reason
    bad = set_(Parameter("gamma", value=1.0))[0]  # in the range, but gamma < 1 is open (our callback)
    assert not bad.successful and "gamma must be < 1, got 1.0" in bad.reason
    bad = set_(Parameter("method", value="magic"))[0]
    assert not bad.successful and "method must be one of" in bad.reason
    bad = set_(Parameter("map_file", value="other.yaml"))[0]
    assert not bad.successful and "read-only" in bad.reason
    assert node.get_parameter("gamma").value == 0.9

    ok = set_(Parameter("method", value="mle"), Parameter("prior_strength", value=5))
    assert all(r.successful for r in ok), [r.reason for r in ok]
    assert node.get_parameter("prior_strength").value == 5.0
    # it takes effect at the next update: the published estimate becomes the offline MLE's
    request_update(world, "the MLE update")
    wait_for(lambda: listener.diag().get("method") == "mle", 10, "diagnostics of the MLE update")
    cfg = EstimatorConfig(method="mle", prior_strength=5.0)
    ref = make_estimator("mle").fit(IRLDProblem.create(world["map"], cfg), sim.transitions)
    np.testing.assert_allclose(model_probs(listener.person_model[-1])[0], ref.probs, rtol=0, atol=1e-9)


def test_save_writes_log_snapshot_and_map(world):
    estimated(world)
    listener, state = world["listener"], world["state"]
    response = call_trigger(world["client"], "/estimator/save")
    assert response.success, response.message
    snap = json.loads((state / "estimate.json").read_text())
    msg = listener.person_model[-1]
    assert np.array_equal(np.array(snap["probs"]).reshape(-1), np.array(msg.probs))
    # ~/person_model is the saved estimate, field by field
    fields = fields_of_person_model(msg)
    assert list(fields) == list(FIELDS)
    assert fields["tile_types"] == snap["tile_names"] and fields["method"] == snap["method"]
    assert fields["actions"] == fields["outcomes"] == ["up", "right", "down", "left", "stay"]
    np.testing.assert_array_equal(fields["prob_std"], np.array(snap["prob_std"], dtype=float).reshape(-1))  # NaN where null
    assert fields["action_identifiable"] == np.array(snap["action_identifiable"]).reshape(-1).tolist()
    assert fields["identifiable"] == snap["identifiable"]
    np.testing.assert_array_equal([fields["beta"], fields["beta_std"]], np.array([snap["beta"], snap["beta_std"]], dtype=float))
    assert (fields["gamma"], fields["backup"]) == (snap["config"]["gamma"], snap["config"]["backup"]) == (0.9, EstimatorConfig.backup)
    assert fields["converged"] == snap["converged"] and fields["sequence"] == snap["last_seq"] == len(world["sim"].transitions) - 1
    assert fields["n_transitions"] == snap["n_transitions"] == 750 and fields["n_episodes"] == snap["n_episodes"] == 50
    assert fields["status"].startswith(f"ok: {snap['method']} on 750 transitions")
    assert msg.header.frame_id == "map" and msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == snap["stamp_ns"]
    data = (state / "transitions.log").read_bytes()
    assert data.startswith(MAGIC)
    records, end = decode_records(data)
    assert end == len(data) and len(records) == len(world["sim"].transitions)
    assert [r.s for r in records] == world["sim"].transitions.s.tolist()
    assert load_map(state / "map.yaml").tile_names == ("land", "pit")


def test_reset_clears_transitions_and_estimate(world):
    estimated(world)
    listener, state = world["listener"], world["state"]
    before = len(listener.capability)
    response = call_trigger(world["client"], "/estimator/reset")
    world["published"] = world["estimated"] = False
    assert response.success and "750" in response.message
    wait_for(lambda: len(listener.capability) > before, 10, "the capability map after reset")
    assert set(listener.capability[-1].data) == {-1}
    assert np.isnan(listener.person_model[-1].probs).all() and listener.person_model[-1].sequence == -1
    wait_for(lambda: listener.diag().get("buffered_transitions") == "0", 5, "an empty buffer in diagnostics")
    assert decode_records((state / "transitions.log").read_bytes())[0] == []
    assert not (state / "estimate.json").exists()
    assert not call_trigger(world["client"], "/estimator/update_now").success


def test_reset_supersedes_a_running_update(world):
    client, listener, node, sim = world["client"], world["listener"], world["node"], world["sim"]
    params = AsyncParameterClient(client, "/estimator")
    assert params.wait_for_services(timeout_sec=10.0)
    future = params.set_parameters([Parameter("method", value="ed")])
    wait_for(future.done, 10, "set method ed")
    person = PersonPublisher(client, world["map"], GridGeometry(7, 7))
    assert person.wait_for_subscribers()
    person.publish_all(sim.transitions)
    n = len(sim.transitions)
    wait_for(lambda: listener.diag().get("accepted_transitions") == str(n), 20, f"{n} accepted transitions again")
    superseded = int(listener.diag()["superseded_updates"])
    assert call_trigger(client, "/estimator/update_now").success  # a cold ED fit on 750 transitions
    assert node.runtime.controller.worker.wait_running(10), "the update never started"
    n_maps = len(listener.capability)
    assert call_trigger(client, "/estimator/reset").success
    world["published"] = world["estimated"] = False
    wait_for(lambda: int(listener.diag().get("superseded_updates", "0")) == superseded + 1, 60, "the update to be superseded")
    time.sleep(0.3)
    assert len(listener.capability) == n_maps + 1 and set(listener.capability[-1].data) == {-1}, "only the reset's map is published"
    assert listener.diag()["buffered_transitions"] == "0"


def test_lifecycle_node_publishes_and_accepts_only_while_active(world, tmp_path):
    spinner, client, world_listener = world["spinner"], world["client"], world["listener"]
    overrides = [
        Parameter("map_file", value="designed"),
        Parameter("method", value="mle"),
        Parameter("state_dir", value=str(tmp_path)),
        Parameter("diagnostics_period", value=0.2),
    ]
    logged: list[str] = []
    rosout = client.create_subscription(
        Log,
        "/rosout",
        lambda m: logged.append(m.msg) if m.name == "managed" else None,
        QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    node = spinner.add(LifecycleEstimatorNode("managed", context=spinner.context, parameter_overrides=overrides))
    listener = Listener(client, "/managed")
    change = client.create_client(ChangeState, "/managed/change_state")
    assert change.wait_for_service(timeout_sec=10.0)

    def transition(tid: int) -> bool:
        future = change.call_async(ChangeState.Request(transition=Transition(id=tid)))
        wait_for(future.done, 10, f"lifecycle transition {tid}")
        return future.result().success

    def estimator_statuses_pass(n: int) -> None:
        """Wait for n more statuses of the always-active /estimator (same period): time for /managed's timers to fire."""
        before = world_listener.status_count("/estimator")
        wait_for(
            lambda: world_listener.status_count("/estimator") >= before + n,
            30,
            f"{n} more /estimator diagnostics",
            detail=lambda: f"{world_listener.status_count('/estimator') - before} came",
        )

    assert node.runtime is None
    assert transition(Transition.TRANSITION_CONFIGURE)
    runtime = node.runtime
    response = call_trigger(client, "/managed/update_now")
    assert not response.success and response.message == "node is not active: activate it to update"

    person = PersonPublisher(client, world["map"], GridGeometry(7, 7))
    assert person.wait_for_subscribers()
    inactive = lambda: runtime.controller.ingest.rejected[I.INACTIVE]  # noqa: E731 - the node publishes no diagnostics while inactive
    assert person.handshake(lambda: inactive() > 0), "the node never heard us"
    ep = world["sim"].transitions
    one = Transitions(ep.s[:15], ep.a[:15], ep.s_next[:15], ep.episode[:15])
    refused = inactive()
    person.publish_all(one)  # inactive: refused and counted (16 poses, 16 actions, start, end)
    wait_for(lambda: inactive() >= refused + 34, 10, "inactive rejections", detail=lambda: dict(runtime.controller.ingest.rejected))
    wait_for(lambda: runtime.outputs.capability.get_subscription_count() > 0, 10, "our capability map subscription to match")
    estimator_statuses_pass(5)
    assert listener.capability == [] and listener.person_model == [] and listener.markers == [], "published while inactive"
    assert listener.status_count() == 0, "diagnostics published while inactive"

    assert transition(Transition.TRANSITION_ACTIVATE)
    wait_for(lambda: listener.capability and listener.person_model, 10, "the latched estimate after activate")
    assert set(listener.capability[-1].data) == {-1}, "no estimate yet: every cell unknown"
    diag = wait_for(listener.diag, 10, "diagnostics after activate")
    assert diag["lifecycle_state"] == "active" and int(diag["rejected.node_inactive"]) >= refused + 34
    person.publish_all(one)
    wait_for(lambda: listener.diag().get("updates") == "1", 20, "an update after the episode ended")
    assert listener.diag()["accepted_transitions"] == "15"

    assert transition(Transition.TRANSITION_DEACTIVATE)
    wait_for(lambda: listener.diag().get("lifecycle_state") == "inactive", 10, "the last diagnostics, saying inactive")
    assert listener.diag()["_message"].startswith("node is inactive")
    n_status, n_maps = listener.status_count(), len(listener.capability)
    response = call_trigger(client, "/managed/update_now")
    assert not response.success and response.message == "node is not active: activate it to update"
    estimator_statuses_pass(5)
    assert listener.status_count() == n_status and len(listener.capability) == n_maps, "published while inactive"

    assert transition(Transition.TRANSITION_CLEANUP)
    assert node.runtime is None
    for word in ("configured", "activated", "deactivated", "cleaned up"):
        wait_for(lambda w=word: any(m.startswith(w) for m in logged), 10, f"the log line of the {word!r} transition", detail=lambda: logged)
    client.destroy_subscription(rosout)
    spinner.remove(node)


def test_lifecycle_configure_fails_on_bad_map_file(world, tmp_path):
    spinner = world["spinner"]
    overrides = [Parameter("map_file", value=str(tmp_path / "missing.yaml")), Parameter("state_dir", value=str(tmp_path))]
    node = LifecycleEstimatorNode("managed_bad", context=spinner.context, parameter_overrides=overrides)
    try:
        from rclpy.lifecycle import TransitionCallbackReturn

        assert node.on_configure(None) == TransitionCallbackReturn.FAILURE
        assert node.runtime is None
    finally:
        node.destroy_node()


@pytest.mark.slow
def test_entry_point_accepts_ros_args_and_params_file(tmp_path):
    """`.venv/lib/irld_ros/estimator --ros-args ...` and `irld-ros estimator --ros-args --params-file`."""
    root = Path(__file__).resolve().parents[2]
    exe = root / ".venv" / "lib" / "irld_ros" / "estimator"
    params = tmp_path / "p.yaml"
    params.write_text(
        yaml.safe_dump(
            {
                "/p1/estimator": {
                    "ros__parameters": {"method": "mle", "map_file": "designed", "state_dir": str(tmp_path), "diagnostics_period": 0.2}
                }
            }
        )
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    runs = [
        [
            str(exe),
            "--ros-args",
            "-r",
            "__node:=foo",
            "-p",
            "method:=mle",
            "-p",
            "map_file:=designed",
            "-p",
            f"state_dir:={tmp_path}",
            "-p",
            "diagnostics_period:=0.2",
        ],
        [
            sys.executable,
            "-m",
            "irld_ros",
            "estimator",
            "--ros-args",
            "-r",
            "__ns:=/p1",
            "--params-file",
            str(root / "config" / "estimator.yaml"),
            "--params-file",
            str(params),
        ],
    ]
    spinner = Spinner()
    try:
        for args, ns in zip(runs, ("/foo", "/p1/estimator")):
            listener = Listener(spinner.node(f"probe_{len(ns)}"), ns)
            log = tmp_path / f"log{len(ns)}.txt"
            proc = subprocess.Popen(args, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)
            try:
                wait_for(lambda lis=listener: lis.capability, 30, f"{ns}/capability_map from the entry point")
                wait_for(lambda lis=listener, ns=ns: lis.diag(ns).get("method") == "mle", 10, f"diagnostics of {ns} with method mle")
            finally:
                proc.terminate()  # SIGTERM: clean shutdown
                rc = proc.wait(timeout=20)
            text = log.read_text()
            assert rc == 0 and "Traceback" not in text, text
            time.sleep(0.1)
    finally:
        spinner.close()


@pytest.mark.slow
def test_demo_command_runs_the_node_end_to_end(tmp_path):
    """`irld-ros demo` (the README's main job), with MLE and fewer episodes to keep it short."""
    proc = subprocess.run(
        [sys.executable, "-m", "irld_ros", "demo", "--method", "mle", "--demos", "40", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "capability map published on /irld_demo/estimator/capability_map" in proc.stdout
    assert "estimator node stopped (exit code 0)" in proc.stdout
    grid = json.loads((tmp_path / "estimate.json").read_text())["capability"]
    assert all(grid[r][c] == -1 for r, c in PIT_RING), "MLE never sees a pit: not identifiable"
    assert 0 <= grid[0][0] <= 40
    assert (tmp_path / "capability_map.png").stat().st_size > 1000
