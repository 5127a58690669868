"""The README's main job: the estimator node on the bundled designed-map scenario, end to end.

1. start the estimator node (``python -m irld_ros.ros.estimator_node``, a process of
   its own, exactly as ``ros2 run irld_ros estimator`` runs it) on the designed map;
2. simulate the bundled demonstrations (the thesis's Fig. 2.1 setting: 50 episodes of
   15 steps, beta = 5, seed 0, pits avoided) and publish them over DDS as PoseStamped /
   TwistStamped per the pairing contract;
3. wait until the node has published a capability map fitted on every transition;
4. print it as a text grid with the estimated transition parameters, save a PNG plot;
5. stop the node with SIGINT and check it exited cleanly.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from irld_msgs.msg import PersonModel as PersonModelMsg

from ..core.config import EstimatorConfig
from ..core.demos import simulate_demos
from ..core.dynamics import true_dynamics
from ..core.errors import IRLDError
from ..core.geometry import GridGeometry
from ..core.gridworld import ACTIONS
from ..core.maps.thesis import designed_map
from ..core.scenarios import PersonModel
from ..node.capability import format_grid, plot_grid
from ..node.person_model import probs_of_fields
from .convert import fields_of_person_model, grid_values
from .person import PersonPublisher
from .runtime import LATCHED


class _Outputs:
    """The latest estimator outputs and diagnostics seen by the demo's node."""

    def __init__(self, node: Node, ns: str) -> None:
        self.lock = threading.Lock()
        self.capability: OccupancyGrid | None = None
        self.person_model: PersonModelMsg | None = None
        self.diag: dict[str, str] = {}
        self.ns = ns
        node.create_subscription(OccupancyGrid, f"{ns}/capability_map", self._set("capability"), LATCHED)
        node.create_subscription(PersonModelMsg, f"{ns}/person_model", self._set("person_model"), LATCHED)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)

    def _set(self, name: str):
        def callback(msg) -> None:
            with self.lock:
                setattr(self, name, msg)

        return callback

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == self.ns:
                with self.lock:
                    self.diag = {kv.key: kv.value for kv in st.values}


def _wait(predicate, timeout: float, what: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc.poll() is not None:
            raise IRLDError(f"the estimator node exited with code {proc.returncode} while waiting for {what}")
        time.sleep(0.05)
    raise IRLDError(f"timed out after {timeout:g} s waiting for {what}")


def run_demo(
    out: Path,
    *,
    method: str = EstimatorConfig.method,
    demos: int = PersonModel.demos,
    length: int = PersonModel.length,
    seed: int = 0,
    timeout: float = 120.0,
    namespace: str = "/irld_demo",
) -> int:
    """Run the end-to-end demo; writes capability_map.png and estimate.json under ``out``.

    Node and topics live in ``namespace``, so an estimator already running on the same
    ROS domain is not disturbed.
    """
    out.mkdir(parents=True, exist_ok=True)
    state = out / "state"
    shutil.rmtree(state, ignore_errors=True)  # a fresh node, not one resumed from an earlier demo
    tile_map = designed_map()
    sim = simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=EstimatorConfig.beta,
        gamma=EstimatorConfig.gamma,
        n_demos=demos,
        length=length,
        rng=np.random.default_rng(seed),
        reject_tile_types=("pit",),
    )
    n = len(sim.transitions)
    node_log = out / "node.log"
    cmd = [
        sys.executable,
        "-m",
        "irld_ros.ros.estimator_node",
        "--ros-args",
        "-p",
        "map_file:=designed",
        "-p",
        f"method:={method}",
        "-p",
        f"state_dir:={state}",
        "-p",
        "diagnostics_period:=0.2",
        "-r",
        f"__ns:={namespace}",
    ]
    print(f"[demo] starting the estimator node ({method}, designed map): {' '.join(cmd[1:])}")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=node_log.open("w"), stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    context = Context()
    rclpy.init(context=context, args=[])
    node = Node("irld_demo_person", namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        outputs = _Outputs(node, f"{namespace}/estimator")
        person = PersonPublisher(node, tile_map, GridGeometry(*tile_map.shape))
        _wait(lambda: person.wait_for_subscribers(0.1), 30, "the node's subscriptions", proc)
        if not person.handshake(lambda: int(outputs.diag.get("received.episode", "0")) > 0, 30):
            raise IRLDError("the estimator node never received the demo's messages")
        print(f"[demo] publishing {sim.transitions.n_episodes} episodes ({n} transitions) on human/pose, human/action, human/episode")
        person.publish_all(sim.transitions, pi=sim.pi)
        _wait(lambda: outputs.diag.get("accepted_transitions") == str(n), 30, f"the node to accept {n} transitions", proc)
        print(f"[demo] the node accepted all {n} transitions; waiting for the estimate that uses all of them")
        _wait(
            lambda: outputs.diag.get("estimate_seq") == str(n - 1)
            and outputs.diag.get("update_running") == "false"
            and outputs.capability is not None
            and outputs.person_model is not None
            and outputs.person_model.sequence == n - 1,
            timeout,
            "the capability map fitted on every transition",
            proc,
        )
        time.sleep(0.3)  # the latched outputs of that update are published before its diagnostics
        with outputs.lock:
            grid, model, diag = grid_values(outputs.capability), outputs.person_model, dict(outputs.diag)
        fields = fields_of_person_model(model)
        probs, names = probs_of_fields(fields)[0], fields["tile_types"]
        print(
            f"\ncapability map published on {namespace}/estimator/capability_map after {time.monotonic() - t0:.1f} s "
            f"({diag.get('updates')} online updates, last: {diag.get('last_update_result')}):"
        )
        print("0 = the person reliably achieves intended moves ... 100 = cannot move, ? = not identifiable\n")
        print(format_grid(grid))
        print(f"\nestimated P(intended move happens) per tile type ({namespace}/estimator/person_model, probs diagonal):")
        for k, name in enumerate(names):
            diagonal = ", ".join(f"{ACTIONS[a]} {probs[k, a, a]:.2f}" for a in range(5))
            print(f"  {name:>6}: {diagonal}   identifiable: {str(fields['identifiable'][k]).lower()}")
        png = out / "capability_map.png"
        plot_grid(grid, str(png), title=f"capability map ({method}, designed map, {n} transitions)")
        (out / "estimate.json").write_text(json.dumps({"person_model": fields, "capability": grid.tolist(), "diagnostics": diag}, indent=1))
        print(f"\n[demo] wrote {png}, {out / 'estimate.json'}; node log {node_log}")
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    print(f"[demo] estimator node stopped (exit code {proc.returncode})")
    return 0 if proc.returncode == 0 else 1
