"""Fleet benchmark: N simulated bags estimated on Dask, one worker against two, and on a
separately started ``dask scheduler`` with two ``dask worker`` processes.

Usage::

    python benchmarks/bench_fleet.py [--bags 200] [--demos 20] [--rounds 4] [--method ed] [--out benchmarks/bench_fleet.json]

The bags are ``irld-ros simulate`` bags (``simulate_to_bag``, seeds 0..N-1, the designed
map, ``--demos`` episodes each) written to a temporary directory, generated on the fleet
themselves (not timed).  Each configuration runs ``irld_ros.bags.estimate.estimate_bag``
on every bag through :func:`irld_ros.experiments.fleet.fleet_map`.  The 1- and 2-worker
LocalClusters (:func:`~irld_ros.experiments.fleet.local_cluster`, the one the CLI starts)
are both started and warmed first (a few bags each: imports, compiled kernels; "warm s"),
then take turns on ``--rounds`` slices of the bags, the order alternating, so that the
load of other processes on the shared cores falls on both alike.

Columns: "wall s" from each slice's first submission to its last result, summed; "s/bag"
= wall / N; "speed-up" = the 1-worker wall / this wall, with the per-round ratios
beside it; "task s/bag" the mean of each bag's own seconds inside its worker; "cpu" = the
tasks' CPU seconds / their wall seconds (below 1: a task waited for a core that another
process held); "busy" = the tasks' seconds / (workers x wall) (near 1: the workers
waited on nothing but their tasks).  "same" says whether every bag's result (timings
aside) equals the 1-worker run's.  The separate clusters are two ``dask worker``
processes of ``--separate-nworkers`` one-thread workers each.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from irld_ros.commands.flags import NumberList, OneLineParser, OutputPath, count  # noqa: E402
from irld_ros.core.config import METHODS  # noqa: E402


def simulate(task: tuple[int, int, str]) -> str:
    """Write bag ``seed`` with ``demos`` episodes to ``path``; its path."""
    from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag

    seed, demos, path = task
    simulate_to_bag(SimulationSettings(seed=seed, demos=demos).validate(), path)
    return path


def timed_estimate(path: str, method: str) -> tuple[dict[str, Any], float]:
    """``estimate_bag(path, method)`` and the CPU seconds it took in its worker."""
    from irld_ros.bags.estimate import estimate_bag

    cpu0 = time.process_time()
    result = estimate_bag(path, method)
    return result, time.process_time() - cpu0


def comparable(value: Any) -> Any:
    """A bag's result without its timings (``timing``, ``wall_time_s``), recursively."""
    if isinstance(value, dict):
        return {k: comparable(v) for k, v in value.items() if k not in ("timing", "wall_time_s")}
    if isinstance(value, list):
        return [comparable(v) for v in value]
    return value


def run_config(name: str, bags: list[str], method: str, address: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Estimate ``bags`` on the cluster at ``address``; its measures and the results."""
    from irld_ros.experiments.fleet import fleet_map

    load_before = os.getloadavg()[0]
    run = fleet_map(functools.partial(timed_estimate, method=method), bags, scheduler=address, desc=name)
    pairs = run.values(label=str)
    results = [r for r, _ in pairs]
    task_s = sum(r["timing"]["total_s"] for r in results)
    row = {
        "config": name,
        "workers": run.workers,
        "bags": len(bags),
        "wall_s": run.wall_s,
        "task_s": task_s,
        "cpu_s": sum(c for _, c in pairs),
        "load": [load_before, os.getloadavg()[0]],
    }
    return row, results


def merge(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Configuration ``name``'s rounds summed."""
    out = {"config": name, "workers": rows[0]["workers"], "rounds": len(rows)}
    for key in ("bags", "wall_s", "task_s", "cpu_s"):
        out[key] = sum(r[key] for r in rows)
    out["round_wall_s"] = [r["wall_s"] for r in rows]
    out["load"] = [x for r in rows for x in r["load"]]
    out["s_per_bag"] = out["wall_s"] / out["bags"]
    out["task_s_per_bag"] = out["task_s"] / out["bags"]
    out["cpu"] = out["cpu_s"] / out["task_s"]
    out["busy"] = out["task_s"] / (out["workers"] * out["wall_s"])
    return out


def warm(name: str, bags: list[str], method: str, address: str) -> float:
    """Seconds to run ``bags`` once on a fresh cluster (imports, compiled kernels), untimed otherwise."""
    t0 = time.perf_counter()
    run_config(name + " warm-up", bags, method, address)
    return time.perf_counter() - t0


def separate_cluster(tmp: Path, n_processes: int, nworkers: int) -> tuple[list[subprocess.Popen], str]:
    """``dask scheduler`` and ``n_processes`` ``dask worker`` processes of ``nworkers`` one-thread
    workers each, on 127.0.0.1; the processes and the scheduler's address."""
    dask = str(Path(sys.executable).parent / "dask")
    sched_file = tmp / "scheduler.json"
    logs = open(tmp / "dask.log", "w")  # noqa: SIM115 -- closed with the processes' end
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=logs,
            stderr=logs,
        )
    ]
    deadline = time.monotonic() + 60
    while not sched_file.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    if not sched_file.exists():
        raise RuntimeError(f"dask scheduler wrote no {sched_file} in 60 s (see {tmp / 'dask.log'})")
    time.sleep(0.5)
    address = json.loads(sched_file.read_text())["address"]
    for _ in range(n_processes):
        procs.append(
            subprocess.Popen(
                [dask, "worker", address, "--nworkers", str(nworkers), "--nthreads", "1", "--no-dashboard", "--local-directory", str(tmp)],
                stdout=logs,
                stderr=logs,
            )
        )
    return procs, address


def stop(procs: list[subprocess.Popen]) -> None:
    """Terminate the processes this benchmark started, workers first."""
    for p in reversed(procs):
        p.terminate()
    for p in reversed(procs):
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bags", type=count("bags"), default=200, help="simulated bags (default: %(default)s)")
    parser.add_argument("--demos", type=count("demos"), default=20, help="episodes per bag (default: %(default)s)")
    parser.add_argument(
        "--rounds", type=count("rounds"), default=4, help="slices the 1- and 2-worker runs alternate on (default: %(default)s)"
    )
    parser.add_argument("--method", choices=METHODS, default="ed", help="estimator (default: %(default)s)")
    parser.add_argument(
        "--separate-nworkers",
        type=NumberList(count("separate nworkers"), "separate nworkers"),
        default="1,2",
        help="one separate cluster per value: `dask scheduler` + two `dask worker` processes of that many workers each (default: %(default)s)",
    )
    parser.add_argument(
        "--out", type=OutputPath("JSON", is_file=True), default=ROOT / "benchmarks" / "bench_fleet.json", help="JSON output"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from irld_ros.experiments.fleet import fleet_map, local_cluster

    method, rows, warm_s = args.method, [], {}
    with tempfile.TemporaryDirectory(prefix="bench_fleet_") as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        tasks = [(seed, args.demos, str(tmp / f"person_{seed:04d}.mcap")) for seed in range(args.bags + 4)]
        generated = fleet_map(simulate, tasks, workers=2, desc="simulate").values()
        warm_bags, bags = generated[args.bags :], generated[: args.bags]
        print(f"{len(generated)} bags of {args.demos} episodes simulated in {time.perf_counter() - t0:.1f} s", flush=True)
        slices = [bags[i :: args.rounds] for i in range(args.rounds)]
        results: dict[str, list[Any]] = {}
        with local_cluster(1) as one, local_cluster(2) as two:
            clusters = {"local-1": one.scheduler_address, "local-2": two.scheduler_address}
            warm_s = {name: warm(name, warm_bags, method, address) for name, address in clusters.items()}
            per_round: dict[str, list[dict[str, Any]]] = {name: [] for name in clusters}
            for r, chunk in enumerate(slices):
                for name in list(clusters)[:: 1 if r % 2 == 0 else -1]:
                    row, res = run_config(f"{name} round {r + 1}", chunk, method, clusters[name])
                    per_round[name].append(row)
                    results.setdefault(name, [None] * len(bags))
                    for j, value in zip(range(r, len(bags), args.rounds), res):
                        results[name][j] = comparable(value)
        rows = [merge(name, per_round[name]) | {"warm_s": warm_s[name]} for name in clusters]
        for nworkers in map(int, args.separate_nworkers):
            procs, address = separate_cluster(tmp, 2, nworkers)
            try:
                name = f"separate-2x{nworkers}"
                w = warm(name, warm_bags, method, address)
                row, res = run_config(name, bags, method, address)
                rows.append(merge(name, [row]) | {"warm_s": w})
                results[name] = [comparable(v) for v in res]
            finally:
                stop(procs)
    base = rows[0]
    print(
        f"\n{'config':<14} {'workers':>7} {'bags':>5} {'warm s':>7} {'wall s':>7} {'s/bag':>6} {'speed-up':>8} {'per round':>20}"
        f" {'task s/bag':>10} {'cpu':>5} {'busy':>5} {'load':>9} {'same':>5}"
    )
    for r in rows:
        r["same"] = results[r["config"]] == results[base["config"]]
        r["speedup"] = base["wall_s"] / r["wall_s"]
        rounds = " ".join(f"{b / w:.2f}" for b, w in zip(base["round_wall_s"], r["round_wall_s"])) if r["rounds"] == base["rounds"] else "-"
        load = f"{min(r['load']):.1f}-{max(r['load']):.1f}"
        print(
            f"{r['config']:<14} {r['workers']:>7} {r['bags']:>5} {r['warm_s']:7.1f} {r['wall_s']:7.1f} {r['s_per_bag']:6.3f} {r['speedup']:8.2f}"
            f" {rounds:>20} {r['task_s_per_bag']:10.3f} {r['cpu']:5.2f} {r['busy']:5.2f} {load:>9} {str(r['same']):>5}"
        )
    machine = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "processor": platform.processor(),
    }
    settings = {
        "bags": args.bags,
        "demos": args.demos,
        "rounds": args.rounds,
        "method": method,
        "separate_nworkers": [int(n) for n in args.separate_nworkers],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine, "settings": settings, "fleet": rows}, indent=1))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
