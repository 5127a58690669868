"""The estimator node on a building map: start-up and the first update while a replay feeds it.

Each run starts the node (a process of its own, the default parameters: ED, Laplace
uncertainty, the pose noise estimated, an update at each episode's end) on the nav2 depot
building (``maps/depot_building.yaml``, 1,846 person cells) and replays a simulated bag of
``--demos`` episodes of that building into it with ``irld-ros replay --rate RATE`` (a
process of its own too, sharing the cores). Per run:

- ``startup_s``: process start to the node's first ``/diagnostics`` status;
- ``first_update_fit_s`` / ``first_update_latency_s``: the first update's fit (the
  diagnostics' ``fit_wall_time_s``) and the node's latency from the data to the published
  estimate (``last_update_latency_s``), with the transitions buffered when it was published;
- the later updates' fit times while the replay ran.

The runs alternate between Numba's compilation cache warm (the set-up's, beside
``irld_ros/core/kernels.py``) and cold (``NUMBA_CACHE_DIR`` an empty directory: every kernel
compiles on first use, which is in the first update, not at start-up), and with
``--baseline DIR`` the node of an older checkout.

    python benchmarks/bench_building_node.py [--runs 2] [--rate 5] [--baseline DIR] [--out benchmarks/results/building_node.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

ROOT = Path(__file__).resolve().parents[1]
BUILDING = ROOT / "maps" / "depot_building.yaml"


class Diagnostics:
    """Every ``/estimator`` diagnostics status, with the time it arrived."""

    def __init__(self, node: Node) -> None:
        self.lock = threading.Lock()
        self.seen: list[tuple[float, dict[str, str]]] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == "/estimator":
                with self.lock:
                    self.seen.append((time.perf_counter(), {kv.key: kv.value for kv in st.values}))

    def updates(self) -> list[dict[str, str]]:
        """The first status of each update count > 0."""
        out: dict[int, dict[str, str]] = {}
        with self.lock:
            for _, values in self.seen:
                n = int(values.get("updates", "0"))
                if n > 0 and n not in out and "fit_wall_time_s" in values:
                    out[n] = values
        return [out[k] for k in sorted(out)]


def wait(predicate, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")


def one_run(node: Node, bag: Path, work: Path, *, cold: bool, rate: str, index: int, src: Path | None = None) -> dict:
    diag = Diagnostics(node)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if src is not None:  # the node of another checkout (the working directory comes first on sys.path with -m)
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    if cold:
        cache = work / f"numba_cold_{index}"
        cache.mkdir()
        env["NUMBA_CACHE_DIR"] = str(cache)
    state = work / f"state_{index}"
    args = ["-p", f"map_file:={BUILDING}", "-p", f"state_dir:={state}", "-p", "diagnostics_period:=0.1"]
    log = (work / f"node_{index}.log").open("w")
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "irld_ros.ros.estimator_node", "--ros-args", *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=src or ROOT,
    )
    try:
        wait(lambda: bool(diag.seen), 120, "the node's first diagnostics")
        startup = diag.seen[0][0] - t0
        load = os.getloadavg()[0]
        replay = subprocess.run(
            [sys.executable, "-m", "irld_ros.cli", "replay", str(bag), "--rate", rate, "--wait-for-subscribers", "20", "--quiet"],
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        if replay.returncode != 0:
            raise RuntimeError(replay.stderr)
        wait(lambda: bool(diag.updates()), 120, "the first update")
        ups = diag.updates()
    finally:
        proc.send_signal(2)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
    first = ups[0]
    return {
        "cache": "baseline" if src is not None else "cold" if cold else "warm",
        "startup_s": startup,
        "load_1min": load,
        "first_update_fit_s": float(first["fit_wall_time_s"]),
        "first_update_latency_s": float(first["last_update_latency_s"]),
        "buffered_at_first_update": int(first.get("buffered_transitions", "0")),
        "updates_during_replay": len(ups),
        "later_fit_s": [float(u["fit_wall_time_s"]) for u in ups[1:]],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=2, help="runs per cache state, alternating (default 2)")
    p.add_argument("--rate", default="5", help="replay speed factor (default 5)")
    p.add_argument("--demos", type=int, default=20, help="episodes of the simulated bag (default 20)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "building_node.json")
    p.add_argument("--baseline", type=Path, help="an older checkout (git worktree add DIR COMMIT) whose node runs too, alternating")
    args = p.parse_args(argv)
    from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag

    context = Context()
    rclpy.init(context=context, args=[])
    node = Node("bench_building_node", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin)
    spin.start()
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            bag = work / "depot.mcap"
            simulate_to_bag(SimulationSettings(map=str(BUILDING), seed=3, demos=args.demos), bag)
            kinds = ["warm", "cold"] + (["baseline"] if args.baseline else [])
            for i in range(len(kinds) * args.runs):
                kind = kinds[i % len(kinds)]
                src = args.baseline if kind == "baseline" else None
                rows.append(one_run(node, bag, work, cold=kind == "cold", rate=args.rate, index=i, src=src))
                r = rows[-1]
                print(
                    f"  {r['cache']:4}: start-up {r['startup_s']:.2f} s, first update fit {r['first_update_fit_s']:.2f} s "
                    f"(latency {r['first_update_latency_s']:.2f} s, {r['buffered_at_first_update']} transitions buffered), "
                    f"{r['updates_during_replay']} updates, load {r['load_1min']:.1f}"
                )
    finally:
        executor.shutdown(timeout_sec=2.0)
        spin.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    summary = {}
    for cache in ("warm", "cold", "baseline"):
        sel = [r for r in rows if r["cache"] == cache]
        if not sel:
            continue
        summary[cache] = {
            k: statistics.median(r[k] for r in sel) for k in ("startup_s", "first_update_fit_s", "first_update_latency_s", "load_1min")
        }
        later = [x for r in sel for x in r["later_fit_s"]]
        summary[cache]["later_fit_median_s"] = statistics.median(later) if later else float("nan")
    print(f"\n| cache | start-up | first update fit | first update latency | later fits (median) | load |  ({args.runs} runs each)")
    print("|---|---|---|---|---|---|")
    for cache, s in summary.items():
        print(
            f"| {cache} | {s['startup_s']:.2f} s | {s['first_update_fit_s']:.2f} s | {s['first_update_latency_s']:.2f} s "
            f"| {s['later_fit_median_s']:.2f} s | {s['load_1min']:.1f} |"
        )
    lines = [
        f"# The estimator node on the depot building (bench_building_node.py, replay rate {args.rate}, {args.runs} runs per cache)\n",
        "| cache | start-up | first update fit | first update latency | later fits (median) | load |",
        "|---|---|---|---|---|---|",
    ]
    for cache, s in summary.items():
        lines.append(
            f"| {cache} | {s['startup_s']:.2f} s | {s['first_update_fit_s']:.2f} s | {s['first_update_latency_s']:.2f} s "
            f"| {s['later_fit_median_s']:.2f} s | {s['load_1min']:.1f} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    args.out.write_text(json.dumps({"map": str(BUILDING.relative_to(ROOT)), "rate": args.rate, "runs": rows, "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
