"""Parallel service calls while data flows: every call that reaches the node is answered.

The node runs as a subprocess, spun as ``ros2 run`` spins it (``estimator_node.spin_node``).
A publisher streams pose + action pairs with episode ends (so updates run), while five
clients each send 50 ``~/update_now`` calls at once; every one of the 250 calls must get
its answer, each within a bound.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from ros_util import Listener, Spinner, node_process, wait_for
from std_msgs.msg import String
from std_srvs.srv import Trigger

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.thesis import designed_map
from irld_ros.ros.convert import rclpy_qos
from irld_ros.ros.person import PersonPublisher

CLIENTS, CALLS = 5, 50
ANSWER_BOUND_S = 20.0
"""The time within which every call must be answered (the issue's client timeout)."""


def stream(person: PersonPublisher, stop: threading.Event, rate: float, node) -> int:
    """Publish a random walk of pairs at ``rate`` pairs/s, an episode end every 50, until ``stop``; pairs sent."""
    tile_map = person.tile_map
    succ, rng = successors(tile_map), np.random.default_rng(3)
    s, sent = int(tile_map.start_states[0]), 0
    t_ns = node.get_clock().now().nanoseconds - int(60e9)
    t0 = time.perf_counter()
    while not stop.is_set():
        if sent % 50 == 0:
            person.episode.publish(String(data="start"))
        a = int(rng.integers(0, 5))
        pose, twist = person.messages(s, a, t_ns)
        person.pose.publish(pose)
        person.action.publish(twist)
        s, t_ns, sent = int(succ[s, a]), t_ns + 10_000_000, sent + 1
        if sent % 50 == 0:
            person.episode.publish(String(data="end"))
            t_ns += int(5e9)
        ahead = t0 + sent / rate - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)
    return sent


@pytest.mark.ros
@pytest.mark.slow
def test_parallel_calls_while_data_flows_are_all_answered(tmp_path):
    args = ["--ros-args", "-p", "map_file:=designed", "-p", "method:=mle", "-p", f"state_dir:={tmp_path / 'state'}"]
    args += ["-p", "diagnostics_period:=0.1"]
    proc = node_process(args, log=tmp_path / "node.log")
    spinner = Spinner()
    try:
        feeder = spinner.node("svc_load_feeder")
        listener = Listener(feeder)
        tile_map = designed_map()
        person = PersonPublisher(feeder, tile_map, GridGeometry(*tile_map.shape))
        assert person.wait_for_subscribers(30.0), "the node's readers never matched"
        assert person.handshake(listener.heard_episode_command, 30.0), "the node never counted an episode command"
        clients = []
        for i in range(CLIENTS):  # each client a node of its own, spun by its own thread
            node = spinner.node(f"svc_load_client_{i}")
            client = node.create_client(Trigger, "/estimator/update_now", qos_profile=rclpy_qos(I.SERVICE_QOS))
            assert client.wait_for_service(timeout_sec=30.0), "service /estimator/update_now not available"
            clients.append(client)
        stop = threading.Event()
        sent: list[int] = []
        streamer = threading.Thread(target=lambda: sent.append(stream(person, stop, 1000.0, feeder)), daemon=True)
        streamer.start()
        wait_for(lambda: int(listener.diag().get("accepted_transitions", "0")) > 100, 30, "data flowing into the node")
        answered_at: dict[tuple[int, int], float] = {}
        lock = threading.Lock()
        t0 = time.monotonic()

        def done(key):
            def on_done(_future):
                with lock:
                    answered_at[key] = time.monotonic() - t0

            return on_done

        futures = {}
        for k in range(CALLS):  # all 250 in flight at once, interleaved over the clients
            for i, client in enumerate(clients):
                future = client.call_async(Trigger.Request())
                future.add_done_callback(done((i, k)))
                futures[(i, k)] = future
        wait_for(
            lambda: all(f.done() for f in futures.values()),
            ANSWER_BOUND_S + 10,
            "every call answered",
            detail=lambda: f"{sum(f.done() for f in futures.values())} of {len(futures)} answered",
        )
        stop.set()
        streamer.join(timeout=10)
        results = [f.result() for f in futures.values()]
        assert len(results) == CLIENTS * CALLS
        assert all(r.success for r in results), {r.message for r in results if not r.success}
        assert max(answered_at.values()) <= ANSWER_BOUND_S, f"slowest answer after {max(answered_at.values()):.1f} s"
        diag = listener.fresh_diag()
        assert int(diag["updates"]) >= 1, "no update ran while the calls were served"
    finally:
        spinner.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, (tmp_path / "node.log").read_text()
