"""One state per person over Fast DDS: two estimator processes in the namespaces
/person1 and /person2 under one ROS_HOME, no state_dir given.

Each keeps its state in ``$ROS_HOME/irld_ros/<namespace>/estimator``; a reset of one
leaves the other's transitions in memory and on disk; a third node whose state directory
is already locked refuses to start with one sentence and exit status 2.
"""

from __future__ import annotations

import signal
import subprocess

import numpy as np
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, call_trigger, node_process, wait_for

from irld_ros.core.demos import Transitions, simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.errors import StateDirError
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.persistence import LOG_NAME, StateDir, decode_records
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.lifecycle_node import LifecycleEstimatorNode
from irld_ros.ros.person import PersonPublisher

pytestmark = pytest.mark.ros

PEOPLE = ("/person1", "/person2")


def _args(ns: str) -> list[str]:
    return ["--ros-args", "-p", "map_file:=designed", "-p", "method:=mle", "-p", "diagnostics_period:=0.1", "-r", f"__ns:={ns}"]


def _episodes(data: Transitions, first: int, last: int) -> Transitions:
    keep = (data.episode >= first) & (data.episode < last)
    return Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep])


def _logged(state_dir) -> int:
    data = (state_dir / LOG_NAME).read_bytes()
    records, end = decode_records(data)
    assert end == len(data)
    return len(records)


@pytest.mark.slow
def test_two_namespaced_nodes_keep_their_own_state(tmp_path, monkeypatch):
    ros_home = tmp_path / "ros_home"
    monkeypatch.setenv("ROS_HOME", str(ros_home))  # the nodes' environment; no state_dir parameter
    tile_map = designed_map()
    sim = simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=5.0,
        gamma=0.9,
        n_demos=14,
        length=12,
        rng=np.random.default_rng(5),
        reject_tile_types=("pit",),
    )
    data = {"/person1": _episodes(sim.transitions, 0, 8), "/person2": _episodes(sim.transitions, 8, 14)}
    n = {ns: len(d) for ns, d in data.items()}
    assert n["/person1"] != n["/person2"] and min(n.values()) > 0
    state = {ns: ros_home / "irld_ros" / ns.strip("/") / "estimator" for ns in PEOPLE}
    spinner = Spinner()
    procs: dict[str, subprocess.Popen] = {}
    try:
        for ns in PEOPLE:
            procs[ns] = node_process(_args(ns), log=tmp_path / f"{ns.strip('/')}.log")
        people, listeners = {}, {}
        for ns in PEOPLE:
            node = spinner.add(Node("feeder", namespace=ns, context=spinner.context))
            people[ns] = PersonPublisher(node, tile_map, GridGeometry(7, 7))
            listeners[ns] = Listener(node, ns=f"{ns}/estimator")
        for ns in PEOPLE:
            assert people[ns].wait_for_subscribers(30), f"{ns}/estimator never subscribed"
            assert people[ns].handshake(listeners[ns].heard_episode_command, 20), f"{ns}/estimator never heard us"
        for ns in PEOPLE:
            people[ns].publish_all(data[ns])

        def accepted(ns: str, count: int):
            return lambda: listeners[ns].diag().get("accepted_transitions") == str(count)

        for ns in PEOPLE:
            wait_for(accepted(ns, n[ns]), 30, f"{ns}'s transitions accepted", detail=listeners[ns].diag)
            assert listeners[ns].diag()["state_dir"] == str(state[ns])
            wait_for(lambda ns=ns: _logged(state[ns]) == n[ns], 10, f"{ns}'s log on disk")

        # a third node on a locked state directory refuses to start, in one sentence
        third = node_process(_args("/person1"), log=tmp_path / "third.log")
        assert third.wait(timeout=60) == 2
        text = (tmp_path / "third.log").read_text()
        assert (
            f"state_dir '{state['/person1']}' is in use by another estimator node (/person1/estimator pid {procs['/person1'].pid})" in text
        )
        assert "Traceback" not in text and len(text.strip().splitlines()) == 1, text

        # resetting one person leaves the other's transitions alone
        response = call_trigger(spinner.add(Node("resetter", context=spinner.context)), "/person2/estimator/reset")
        assert response.success and str(n["/person2"]) in response.message, response.message
        wait_for(lambda: listeners["/person2"].diag().get("buffered_transitions") == "0", 10, "person2's empty buffer")
        assert _logged(state["/person2"]) == 0
        assert listeners["/person1"].fresh_diag()["buffered_transitions"] == str(n["/person1"])
        assert _logged(state["/person1"]) == n["/person1"]

        # and so does a restart: person1 comes back with everything it had
        procs["/person1"].send_signal(signal.SIGTERM)
        assert procs["/person1"].wait(timeout=20) == 0
        seen = listeners["/person1"].status_count()
        procs["/person1"] = node_process(_args("/person1"), log=tmp_path / "person1_again.log")
        wait_for(lambda: listeners["/person1"].status_count() > seen, 30, "the restarted person1's diagnostics")
        restored = listeners["/person1"].diag()
        assert restored["buffered_transitions"] == str(n["/person1"]) and "estimate from" in restored["_message"], restored
        for ns in PEOPLE:
            procs[ns].send_signal(signal.SIGTERM)
            assert procs[ns].wait(timeout=20) == 0
        for log in tmp_path.glob("*.log"):
            assert "Traceback" not in log.read_text(), log.read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        spinner.close()


def test_a_locked_state_dir_refuses_the_node_and_fails_configure(tmp_path):
    spinner = Spinner()
    overrides = [Parameter("map_file", value="designed"), Parameter("state_dir", value=str(tmp_path / "state"))]
    held = StateDir(tmp_path / "state", owner="/elsewhere/estimator").acquire()
    try:
        with pytest.raises(StateDirError, match=r"is in use by another estimator node \(/elsewhere/estimator pid \d+\)"):
            EstimatorNode("locked_out", context=spinner.context, parameter_overrides=overrides)
        node = LifecycleEstimatorNode("managed_locked_out", context=spinner.context, parameter_overrides=overrides)
        try:
            assert node.on_configure(None) == TransitionCallbackReturn.FAILURE and node.runtime is None
            held.release()
            assert node.on_configure(None) == TransitionCallbackReturn.SUCCESS
            assert node.runtime is not None and node.runtime.controller.storage.state.locked
        finally:
            node.destroy_node()
        with StateDir(tmp_path / "state") as again:  # destroying the node released the lock
            assert again.locked
    finally:
        held.release()
        spinner.close()
