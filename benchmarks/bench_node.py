"""Estimator-node benchmark over Fast DDS: sustained ingest and update latency.

1. Ingest: the node (a process of its own, MLE, no updates during ingest) receives one
   long episode of pose + action pairs, a random walk on a 20 x 20 map, published at a
   fixed rate by this process (1,000 .. 10,000 pairs/s), then a burst (100,000 messages
   as fast as this process publishes).  Reported per run: pairs sent, received, turned
   into transitions (accepted), the accepted share, the achieved rate, the longest pause
   of the node's diagnostics and what the node reported lost (``lost.*``, ``queue.*``).
   Each run is repeated per publisher QoS: the contract's reliable writer, a best-effort
   writer (as sensor drivers publish) and a reliable keep_all writer with the node's
   readers set to reliable keep_all by ``qos_overrides``; ``--baseline DIR`` runs an older
   checkout's node too, in the same run.  Target: lossless at 5,000 pairs/s.
2. Latency: the node runs ED (warm-started, Laplace uncertainty: the defaults) on a
   random 20 x 20 map; simulated episodes are published one at a time and the time from
   publishing an episode's last pose + action to receiving the capability map stamped
   with that sample is measured.  The first episode's update is cold (no estimate to
   warm-start from), the rest warm.  Target: <= 200 ms.

Run: ``python benchmarks/bench_node.py`` (inside ``scripts/env.sh``'s environment);
writes ``benchmarks/results/node.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import OccupancyGrid
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from irld_ros import interfaces as I
from irld_ros.commands.flags import InputPath, Number, NumberList, OneLineParser, OutputPath, count
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.grid_yaml import save_map
from irld_ros.core.maps.thesis import random_tile_map
from irld_ros.interfaces import LATCHED as LATCHED_QOS
from irld_ros.interfaces import Qos
from irld_ros.ros.convert import rclpy_qos, stamp_to_ns
from irld_ros.ros.person import PersonPublisher, episodes_of

LATCHED = rclpy_qos(LATCHED_QOS)

ROOT = Path(__file__).resolve().parents[1]


class Probe:
    """Subscriptions to the node's capability map and diagnostics; a Trigger client."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.diag: dict[str, str] = {}
        self.maps: list[tuple[int, float]] = []
        self.diag_times: list[float] = []
        self.lock = threading.Lock()
        node.create_subscription(OccupancyGrid, "/estimator/capability_map", self._on_map, LATCHED)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)

    def _on_map(self, msg: OccupancyGrid) -> None:
        with self.lock:
            self.maps.append((stamp_to_ns(msg.header.stamp), time.perf_counter()))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == "/estimator":
                with self.lock:
                    self.diag = {kv.key: kv.value for kv in st.values}
                    self.diag_times.append(time.perf_counter())

    def snapshot(self) -> dict[str, str]:
        with self.lock:
            return dict(self.diag)

    def max_diag_gap(self) -> float:
        """The longest time between two diagnostics statuses since :attr:`diag_times` was cleared (s)."""
        with self.lock:
            t = self.diag_times
            return max((b - a for a, b in zip(t, t[1:])), default=float("nan"))

    def get(self, key: str, default: str = "0") -> str:
        with self.lock:
            return self.diag.get(key, default)

    def trigger(self, name: str, timeout: float = 10.0) -> Trigger.Response:
        client = self.node.create_client(Trigger, name)
        assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        future = client.call_async(Trigger.Request())
        wait(future.done, timeout, name)
        self.node.destroy_client(client)
        return future.result()


def wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.005)
    raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")


def start_node(args: list[str], log: Path, *, src: Path | None = None) -> subprocess.Popen:
    """The node in a process of its own; ``src``: a checkout whose irld_ros it runs (e.g. an older commit)."""
    profile = os.environ.get("BENCH_NODE_PROFILE")  # a path: run the node under cProfile, stats written there
    prefix = ["-m", "cProfile", "-o", f"{profile}.{log.stem}"] if profile else []
    cmd = [sys.executable, *prefix, "-m", "irld_ros.ros.estimator_node", "--ros-args", *args]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    # the working directory comes first on sys.path with -m: the checkout's own
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=src or ROOT)


def stop_node(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def connect(person: PersonPublisher, probe: Probe) -> None:
    wait(lambda: person.wait_for_subscribers(0.1), 30, "the node's subscriptions")
    assert person.handshake(lambda: int(probe.get("received.episode")) > 0, 30), "the node never heard us"


# ------------------------------------------------------------------ ingest


PUBLISHERS = {
    "reliable": I.SAMPLE_WRITER,
    "best_effort": Qos(reliability="best_effort", durability="volatile", depth=100),
    "reliable_keep_all": Qos(reliability="reliable", durability="volatile", history="keep_all"),
}
"""Publisher QoS of the ingest runs: the contract's writer, a sensor driver's (SensorDataQoS-like),
and a writer that never drops what it has not delivered (keep_all)."""

INGEST_VARIANTS = (
    ("reliable", ()),
    ("best_effort", ()),
    ("reliable_keep_all", ("reliability:=reliable", "history:=keep_all")),
)
"""(publisher QoS, node reader overrides for pose and action) of each ingest variant."""


def reader_overrides(policies: tuple[str, ...]) -> list[str]:
    """``-p`` values setting the node's pose and action reader QoS (``qos_overrides``)."""
    return [f"qos_overrides./{topic}.subscription.{p}" for topic in (I.POSE.name, I.ACTION.name) for p in policies]


def random_walk(rng: np.random.Generator, tile_map, pairs: int) -> tuple[np.ndarray, np.ndarray]:
    """States and actions of a walk in which every intended move happens."""
    succ = successors(tile_map)
    states = np.empty(pairs, dtype=np.int64)
    actions = rng.integers(0, 5, size=pairs)
    states[0] = tile_map.start_states[0]
    for i in range(1, pairs):
        states[i] = succ[states[i - 1], actions[i - 1]]
    return states, actions


def publish_waiting(pub, msg) -> int:
    """Publish ``msg``; a keep_all writer whose history is full refuses (rcl error) until the reader
    acknowledges: wait and publish again.  How many times it was refused."""
    for refused in range(10_000):
        try:
            pub.publish(msg)
            return refused
        except RCLError:
            time.sleep(0.001)
    raise TimeoutError("the writer stayed full for 10 s")


def ingest(
    node: Node,
    work: Path,
    *,
    rates: list[float],
    pairs: int,
    burst: int,
    publisher: str,
    overrides: tuple[str, ...],
    code: str,
    src: Path | None,
) -> list[dict]:
    """One node (code ``src``, None: this tree), one publisher QoS: a run per rate, then the burst."""
    rng = np.random.default_rng(0)
    tile_map = random_tile_map(rng, shape=(20, 20), n_goals=3, n_starts=20)
    map_file = work / "ingest_map.yaml"
    save_map(tile_map, map_file)
    slug = f"{code}_{publisher}"
    params = [
        f"map_file:={map_file}",
        "method:=mle",
        f"state_dir:={work / ('ingest_state_' + slug)}",
        "update_on_episode_end:=false",
        "diagnostics_period:=0.2",
        f"max_transitions:={10 * max(pairs, burst)}",
        *(f"{o.split(':=')[0]}:={o.split(':=')[1]}" for o in reader_overrides(overrides)),
    ]
    proc = start_node([arg for p in params for arg in ("-p", p)], work / f"ingest_node_{slug}.log", src=src)
    probe = Probe(node)
    person = PersonPublisher(node, tile_map, GridGeometry(20, 20))
    qos = rclpy_qos(PUBLISHERS[publisher])
    pose_pub, action_pub = node.create_publisher(PoseStamped, I.POSE.name, qos), node.create_publisher(TwistStamped, I.ACTION.name, qos)
    rows = []
    try:
        connect(person, probe)
        wait(lambda: min(pose_pub.get_subscription_count(), action_pub.get_subscription_count()) > 0, 30, "the node's readers")
        for rate, n in [*((r, pairs) for r in rates), *([(float("inf"), burst)] if burst else [])]:
            probe.trigger("/estimator/reset")
            wait(lambda: probe.get("accepted_transitions", "-1") == "0", 10, "the reset in diagnostics")
            states, actions = random_walk(rng, tile_map, n)
            t0_ns = node.get_clock().now().nanoseconds - int(n * 0.01e9) - int(2e9)
            msgs = [person.messages(int(s), int(a), t0_ns + i * 10_000_000) for i, (s, a) in enumerate(zip(states, actions))]
            base_pose = int(probe.get("received.pose"))
            person.episode.publish(String(data="start"))
            time.sleep(0.05)
            probe.diag_times.clear()
            blocked = 0
            t_start = time.perf_counter()
            for i, (pose, twist) in enumerate(msgs):
                if rate != float("inf"):
                    ahead = t_start + i / rate - time.perf_counter()
                    if ahead > 0:
                        time.sleep(ahead)
                blocked += publish_waiting(pose_pub, pose) + publish_waiting(action_pub, twist)
            elapsed = time.perf_counter() - t_start
            time.sleep(0.01)
            person.episode.publish(String(data="end"))
            last, stable_since = -1, time.monotonic()
            while time.monotonic() - stable_since < 1.0:  # until the node's count stops moving
                now = int(probe.get("received.pose"))
                if now != last:
                    last, stable_since = now, time.monotonic()
                if now - base_pose >= n and int(probe.get("accepted_transitions")) >= n - 1:
                    break
                time.sleep(0.05)
            time.sleep(0.3)
            received = int(probe.get("received.pose")) - base_pose
            accepted = int(probe.get("accepted_transitions"))
            row = {
                "code": code,
                "publisher": publisher,
                "reader_overrides": list(overrides),
                "target_rate": rate,
                "burst": rate == float("inf"),
                "pairs_sent": n,
                "pairs_received": received,
                "transitions_accepted": accepted,
                "transitions_expected": n - 1,
                "accepted_share": accepted / (n - 1),
                "lost_pairs": n - received,
                "achieved_rate": n / elapsed,
                "publish_s": elapsed,
                "diagnostics_max_gap_s": probe.max_diag_gap(),
                "publish_blocked": blocked,
                "reported_lost": {k: v for k, v in probe.snapshot().items() if k.startswith(("lost.", "queue.", "rejected."))},
            }
            rows.append(row)
            what = f"burst of {2 * n} messages" if row["burst"] else f"target {rate:>7} pairs/s"
            print(
                f"  [{code}, {publisher}] {what}: achieved {row['achieved_rate']:7.0f}/s, received {received}/{n}, "
                f"accepted {accepted}/{n - 1} ({100 * row['accepted_share']:.1f} %), diagnostics gap {row['diagnostics_max_gap_s']:.2f} s, "
                f"reported {row['reported_lost']}"
            )
    finally:
        rc = stop_node(proc)
        node.destroy_publisher(pose_pub)
        node.destroy_publisher(action_pub)
        print(f"  ingest node exit code {rc}")
    return rows


# ------------------------------------------------------------------ latency


LATENCY_VARIANTS = (
    ("laplace", (), "default"),
    ("none", (), "default"),
    ("laplace", ("prior_strength:=1.0", "multi_start:=false"), "prior 1, one start"),
)
"""(uncertainty, extra -p parameters, label) of each latency run; the last is the setting before the prior-strength study."""


def latency(
    node: Node, work: Path, *, episodes: int, length: int, uncertainty: str, extra: tuple[str, ...] = (), variant: str = "default"
) -> dict:
    rng = np.random.default_rng(1)
    slug = f"{uncertainty}_" + "".join(ch if ch.isalnum() else "_" for ch in variant)
    tile_map = random_tile_map(rng, shape=(20, 20), n_goals=3, n_starts=20)
    map_file = work / f"latency_map_{slug}.yaml"
    save_map(tile_map, map_file)
    sim = simulate_demos(tile_map, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=episodes, length=length, rng=rng)
    params = [
        f"map_file:={map_file}",
        "method:=ed",
        f"uncertainty:={uncertainty}",
        f"state_dir:={work / ('latency_state_' + slug)}",
        "diagnostics_period:=0.05",
        *extra,
    ]
    proc = start_node([arg for p in params for arg in ("-p", p)], work / f"latency_node_{slug}.log")
    probe = Probe(node)
    person = PersonPublisher(node, tile_map, GridGeometry(20, 20))
    rows = []
    try:
        connect(person, probe)
        t = node.get_clock().now().nanoseconds - int(episodes * 10e9)
        for i, ep in enumerate(episodes_of(sim.transitions, pi=None)):
            n_maps = len(probe.maps)
            last_stamp = t + (len(ep.states) - 1) * 10_000_000
            end = person.publish_episode(ep, t0_ns=t, dt_ns=10_000_000, settle_s=0.002)
            t_last = time.perf_counter() - 0.002  # the last pose + action went out just before the settle
            wait(lambda s=last_stamp, k=n_maps: any(stamp == s for stamp, _ in probe.maps[k:]), 120, f"the capability map of episode {i}")
            got = next(tr for stamp, tr in probe.maps[n_maps:] if stamp == last_stamp)
            time.sleep(0.1)  # let the diagnostics of that update arrive
            rows.append(
                {
                    "episode": i,
                    "transitions": int(probe.get("buffered_transitions")),
                    "latency_s": got - t_last,
                    "node_latency_s": float(probe.get("last_update_latency_s", "nan")),
                    "fit_s": float(probe.get("fit_wall_time_s", "nan")),
                    "iterations": int(probe.get("iterations")),
                    "warm": i > 0,
                }
            )
            print(
                f"  latency ({uncertainty}, {variant}) episode {i:2d}: {rows[-1]['latency_s'] * 1e3:7.1f} ms (fit {rows[-1]['fit_s'] * 1e3:7.1f} ms, {rows[-1]['iterations']} iterations, {rows[-1]['transitions']} transitions)"
            )
            t = end + int(5e9)
    finally:
        rc = stop_node(proc)
        print(f"  latency node exit code {rc}")
    warm = np.array([r["latency_s"] for r in rows if r["warm"]])
    return {
        "uncertainty": uncertainty,
        "variant": variant,
        "parameters": list(extra),
        "map": "random 20x20 (seed 1)",
        "episodes": rows,
        "cold_s": rows[0]["latency_s"],
        "warm_median_s": float(np.median(warm)),
        "warm_p90_s": float(np.percentile(warm, 90)),
        "warm_max_s": float(warm.max()),
    }


def build_parser() -> argparse.ArgumentParser:
    """The flags; a bad value is one sentence and exit code 2 before any work."""
    parser = OneLineParser(prog="benchmarks/bench_node.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=count("pairs"), default=10_000, help="pairs per ingest run (default 10000)")
    parser.add_argument(
        "--rates",
        type=NumberList(Number("ingest rate", lo=0.0, open_lo=True, allow_inf=True), "ingest rate"),
        default="1000,2000,5000,10000",
        help="comma-separated ingest rates in pairs/s (default 1000,2000,5000,10000)",
    )
    parser.add_argument(
        "--burst", type=count("burst pairs"), default=50_000, help="pairs of the unpaced burst (default 50000: 100,000 messages)"
    )
    parser.add_argument(
        "--variants",
        default=",".join(v for v, _ in INGEST_VARIANTS),
        help="comma-separated publisher QoS of the ingest runs (default: " + ",".join(v for v, _ in INGEST_VARIANTS) + ")",
    )
    parser.add_argument(
        "--baseline",
        type=InputPath("baseline checkout"),
        help="a checkout of an older commit (git worktree add DIR COMMIT): its node is run too, side by side, with the reliable publisher",
    )
    parser.add_argument("--episodes", type=count("episodes"), default=15, help="episodes of the latency run (default 15)")
    parser.add_argument("--length", type=count("length"), default=30, help="steps per episode (default 30)")
    parser.add_argument("--only", choices=("ingest", "latency"), help="run one part only")
    parser.add_argument(
        "--out", type=OutputPath("JSON", is_file=True), default=ROOT / "benchmarks" / "results" / "node.json", help="JSON output"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring."""
    args = build_parser().parse_args(argv)
    context = Context()
    rclpy.init(context=context, args=[])
    node = Node("bench_node_person", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    results: dict = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "rmw": os.environ.get("RMW_IMPLEMENTATION", "")}
    }
    try:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            results["ingest"], results["latency"] = [], []
            if args.only != "latency":
                print("ingest (MLE node, no updates while ingesting):")
                wanted = args.variants.split(",")
                runs = [("this", pub, ov, None) for pub, ov in INGEST_VARIANTS if pub in wanted]
                if args.baseline is not None:
                    runs.insert(0, ("baseline", "reliable", (), args.baseline))
                for code, pub, ov, src in runs:
                    results["ingest"] += ingest(
                        node,
                        work,
                        rates=list(args.rates),
                        pairs=args.pairs,
                        burst=args.burst,
                        publisher=pub,
                        overrides=ov,
                        code=code,
                        src=src,
                    )
            for unc, extra, variant in LATENCY_VARIANTS if args.only != "ingest" else ():
                print(f"latency (ED warm-started, uncertainty={unc}, {variant}):")
                results["latency"].append(
                    latency(node, work, episodes=args.episodes, length=args.length, uncertainty=unc, extra=extra, variant=variant)
                )
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if args.only and args.out.exists():  # keep the part that was not rerun
        skipped = "latency" if args.only == "ingest" else "ingest"
        results[skipped] = json.loads(args.out.read_text()).get(skipped, [])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print("\n| code | publisher | target (pairs/s) | achieved | received / sent | accepted / expected | share | diagnostics gap |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results["ingest"]:
        target = f"burst {2 * r['pairs_sent']} msgs" if r.get("burst") else f"{r['target_rate']:g}"
        print(
            f"| {r.get('code', 'this')} | {r.get('publisher', 'reliable')} | {target} | {r['achieved_rate']:.0f} | {r['pairs_received']} / {r['pairs_sent']} "
            f"| {r['transitions_accepted']} / {r['transitions_expected']} | {100 * r['transitions_accepted'] / r['transitions_expected']:.1f} % "
            f"| {r.get('diagnostics_max_gap_s', float('nan')):.2f} s |"
        )
    print("\n| latency, 20x20 ED | cold (1st episode) | warm median | warm p90 | warm max |")
    print("|---|---|---|---|---|")
    for r in results["latency"]:  # noqa: B007
        print(
            f"| uncertainty={r['uncertainty']}, {r.get('variant', 'default')} | {r['cold_s'] * 1e3:.0f} ms | {r['warm_median_s'] * 1e3:.0f} ms | {r['warm_p90_s'] * 1e3:.0f} ms | {r['warm_max_s'] * 1e3:.0f} ms |"
        )
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
