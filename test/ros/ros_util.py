"""Helpers of the ROS tests: a spinning executor, latched listeners, bounded waits."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from irld_msgs.msg import PersonModel
from irld_ros.ros.runtime import LATCHED

ROOT = Path(__file__).resolve().parents[2]


def wait_for(
    predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.02, detail: Callable[[], Any] | None = None
) -> Any:
    """Poll ``predicate`` until truthy; fail the test naming ``what`` (and ``detail()``) after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}" + (f"; {detail()}" if detail else ""))


class Spinner:
    """An rclpy context of its own; each node spun by its own executor thread."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
        self._spun: list[tuple[Node, SingleThreadedExecutor, threading.Thread]] = []

    @staticmethod
    def _spin(executor: SingleThreadedExecutor) -> None:
        try:
            executor.spin()
        except Exception:  # noqa: BLE001 - shutdown races end the spin thread
            pass

    def add(self, node: Node) -> Node:
        """Spin ``node`` in a thread of its own."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(node)
        thread = threading.Thread(target=self._spin, args=(executor,), daemon=True)
        thread.start()
        self._spun.append((node, executor, thread))
        return node

    def remove(self, node: Node) -> None:
        """Stop spinning ``node`` and destroy it."""
        for item in list(self._spun):
            if item[0] is node:
                self._spun.remove(item)
                item[1].shutdown(timeout_sec=2.0)
                item[2].join(timeout=5.0)
                node.destroy_node()

    def node(self, name: str) -> Node:
        """A new node in this context, spun."""
        return self.add(Node(name, context=self.context))

    def close(self) -> None:
        """Destroy every node and shut the context down."""
        for node, _, _ in list(self._spun):
            self.remove(node)
        rclpy.try_shutdown(context=self.context)


class Listener:
    """Latched subscriptions to the estimator's outputs and /diagnostics."""

    def __init__(self, node: Node, ns: str = "/estimator") -> None:
        self.node, self.ns = node, ns
        self.person_model: list[PersonModel] = []
        self.capability: list[OccupancyGrid] = []
        self.capability_std: list[OccupancyGrid] = []
        self.capability_fine: list[OccupancyGrid] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.markers: list[MarkerArray] = []
        self._lock = threading.Lock()
        node.create_subscription(PersonModel, f"{ns}/person_model", lambda m: self._add(self.person_model, m), LATCHED)
        node.create_subscription(OccupancyGrid, f"{ns}/capability_map", lambda m: self._add(self.capability, m), LATCHED)
        node.create_subscription(OccupancyGrid, f"{ns}/capability_std", lambda m: self._add(self.capability_std, m), LATCHED)
        node.create_subscription(OccupancyGrid, f"{ns}/capability_map_fine", lambda m: self._add(self.capability_fine, m), LATCHED)
        node.create_subscription(MarkerArray, f"{ns}/markers", lambda m: self._add(self.markers, m), LATCHED)
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self._add(self.diagnostics, m), 10)

    def _add(self, bucket: list, msg: Any) -> None:
        with self._lock:
            bucket.append(msg)

    def diag(self, ns: str | None = None) -> dict[str, str]:
        """Key/values of the newest diagnostics status of node ``ns`` (default: this listener's)."""
        ns = ns or self.ns
        with self._lock:
            for arr in reversed(self.diagnostics):
                for st in arr.status:
                    if st.hardware_id == ns:
                        level = st.level if isinstance(st.level, int) else int.from_bytes(st.level, "little")
                        return {kv.key: kv.value for kv in st.values} | {"_level": str(level), "_message": st.message}
        return {}

    def status_count(self, ns: str | None = None) -> int:
        """How many /diagnostics statuses of node ``ns`` (default: this listener's) arrived."""
        ns = ns or self.ns
        with self._lock:
            return sum(st.hardware_id == ns for arr in self.diagnostics for st in arr.status)

    def heard_episode_command(self) -> bool:
        """The node's diagnostics count at least one human/episode message."""
        return int(self.diag().get("received.episode", "0")) > 0

    def fresh_diag(self, timeout: float = 5.0) -> dict[str, str]:
        """Diagnostics published after this call."""
        with self._lock:
            n = len(self.diagnostics)
        wait_for(lambda: len(self.diagnostics) > n, timeout, "a new /diagnostics message")
        return self.diag()


def call_trigger(node: Node, name: str, timeout: float = 10.0) -> Trigger.Response:
    """Call a std_srvs/Trigger service from a spun node, with a timeout."""
    client = node.create_client(Trigger, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f"service {name} not available after {timeout:g} s")
        future = client.call_async(Trigger.Request())
        wait_for(future.done, timeout, f"the response of {name}")
        return future.result()
    finally:
        node.destroy_client(client)


FASTDDS_PROFILE = ROOT / "config" / "fastdds_estimator.xml"
PROFILE_ENV = {name: str(FASTDDS_PROFILE) for name in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")}
"""The environment the launch files give the node: its Fast DDS participant profile (Fast DDS
2.x, Jazzy, reads the first name; 3.x the second)."""


def fastdds_lease_s(profile: Path) -> float:
    """The leaseDuration (s) that ``profile``'s default participant profile announces."""
    import xml.etree.ElementTree as ET

    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(profile).getroot()
    participant = root.find("p:profiles/p:participant[@is_default_profile='true']", ns)
    assert participant is not None, f"{profile}: no default participant profile"
    lease = participant.find("p:rtps/p:builtin/p:discovery_config/p:leaseDuration", ns)
    assert lease is not None, f"{profile}: no leaseDuration"
    return float(lease.findtext("p:sec", "0", ns)) + float(lease.findtext("p:nanosec", "0", ns)) * 1e-9


def node_process(args: list[str], *, log: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start ``.venv/lib/irld_ros/estimator`` (or the module) as a subprocess, with ``env``
    added to this process's environment."""
    exe = ROOT / ".venv" / "lib" / "irld_ros" / "estimator"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "irld_ros.ros.estimator_node"]
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    return subprocess.Popen([*cmd, *args], stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)


def started_node(args: list[str], listener: Listener, procs: list[subprocess.Popen], *, log: Path) -> subprocess.Popen:
    """:func:`node_process`, appended to ``procs`` (for the caller's cleanup), once its first
    /diagnostics status has reached ``listener``."""
    seen = listener.status_count()
    proc = node_process(args, log=log)
    procs.append(proc)
    wait_for(lambda: listener.status_count() > seen, 60, f"the diagnostics of the node of {log.name}")
    return proc


REPLAY_ONLY = "import sys, irld_ros.cli as c; c.COMMANDS = ('replay',); sys.exit(c.main(sys.argv[1:]))"
"""``irld-ros ARGS`` registering only ``replay`` (other subcommands may import heavy packages)."""


def replay_into_node(spinner: Spinner, bag: Path, tile_map: Any, tmp_path: Path, *, rate: str, params: list | None = None, client: str):
    """Start an EstimatorNode on ``tile_map`` (its state in ``tmp_path / "state"``), replay
    ``bag`` into it with ``irld-ros replay --rate RATE`` and wait until the node received
    every pose, action and episode message the bag holds and applied them (its reorder
    window empty, no episode command held).

    Returns:
        (listener, state_dir) of the node.
    """
    import yaml
    from rclpy.parameter import Parameter

    from irld_ros.bags import BagReader
    from irld_ros.core.maps.grid_yaml import map_to_dict
    from irld_ros.ros.estimator_node import EstimatorNode

    map_file = tmp_path / "map.yaml"
    map_file.write_text(yaml.safe_dump(map_to_dict(tile_map), sort_keys=False))
    state_dir = tmp_path / "state"
    overrides = [
        Parameter("map_file", value=str(map_file)),
        Parameter("state_dir", value=str(state_dir)),
        *(params or []),
        Parameter("update_on_episode_end", value=False),
        Parameter("diagnostics_period", value=0.2),
    ]
    spinner.add(EstimatorNode(context=spinner.context, parameter_overrides=overrides))
    listener = Listener(spinner.node(client))
    replay = subprocess.run(
        [sys.executable, "-c", REPLAY_ONLY, "replay", str(bag), "--rate", rate, "--wait-for-subscribers", "20", "--quiet"],
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert replay.returncode == 0, replay.stderr
    topics = BagReader(bag).topics
    sent = {kind: topics[f"/human/{kind}"].message_count for kind in ("pose", "action", "episode")}

    def received() -> dict[str, int]:
        diag = listener.diag()
        return {kind: int(diag.get(f"received.{kind}", 0)) for kind in sent}

    wait_for(lambda: received() == sent, 30, f"the node to receive every message the replay sent ({sent})", detail=received)

    def applied() -> bool:
        diag = listener.fresh_diag()
        return diag["reorder_waiting"] == diag["held_episode_commands"] == "0"

    wait_for(applied, 30, "the node's reorder window and held episode commands to empty", detail=listener.diag)
    return listener, state_dir


def pose_msg(t_ns: int, x: float, y: float, frame_id: str = "map") -> Any:
    """A PoseStamped at map-frame (x, y), stamped ``t_ns``."""
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    msg.pose.position.x, msg.pose.position.y, msg.pose.orientation.w = float(x), float(y), 1.0
    return msg


def twist_msg(t_ns: int, vx: float, vy: float = 0.0, frame_id: str = "map") -> Any:
    """A TwistStamped of intended velocity (vx, vy), stamped ``t_ns``."""
    from geometry_msgs.msg import TwistStamped

    msg = TwistStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    msg.twist.linear.x, msg.twist.linear.y = float(vx), float(vy)
    return msg


def wait_for_subscribers(*publishers: Any, timeout: float = 20.0) -> None:
    """Wait until each publisher has a subscriber (the node's reader matched)."""
    for pub in publishers:
        wait_for(lambda pub=pub: pub.get_subscription_count() > 0, timeout, f"the node's subscription to {pub.topic_name}")


def model_probs(msg: PersonModel) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """``(probs, prob_std, tile_types)`` of a ``~/person_model`` message, (K, 5, 5) each."""
    shape = (len(msg.tile_types), len(msg.actions), len(msg.outcomes))
    return np.array(msg.probs).reshape(shape), np.array(msg.prob_std).reshape(shape), tuple(msg.tile_types)


def call_service(node: Node, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
    """Call service ``name`` of type ``srv_type`` from a spun node, with a timeout; the response."""
    client = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f"service {name} not available after {timeout:g} s")
        future = client.call_async(request)
        wait_for(future.done, timeout, f"the response of {name}")
        return future.result()
    finally:
        node.destroy_client(client)
