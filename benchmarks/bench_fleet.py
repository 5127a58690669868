"""Fleet benchmark: N simulated bags estimated on Dask, one worker against two, and on a
separately started ``dask scheduler`` with two ``dask worker`` processes.

Usage::

    python benchmarks/bench_fleet.py [--bags 200] [--demos 20] [--method ed] [--out benchmarks/bench_fleet.json]

The bags are ``irld-ros simulate`` bags (``simulate_to_bag``, seeds 0..N-1, the designed
map, ``--demos`` episodes each) written to a temporary directory, generated on the fleet
themselves (not timed).  Each configuration runs ``irld_ros.bags.estimate.estimate_bag``
on every bag through :func:`irld_ros.experiments.fleet.fleet_map`; "wall s" runs from the
first submission to the last result (each worker's imports and first-call warm-up
included), "start s" is the cluster's start-up before it, "s/bag" = wall / N, "task s/bag"
the mean of each bag's own read + fit seconds, "busy" = the tasks' seconds / (workers x
wall): near 1, the workers waited on nothing but the CPU.  "same" says whether every bag's
result (timings aside) equals the 1-worker run's.  Other processes using the cores slow
each task (task s/bag grows): the load average is recorded before and after.  The
separate clusters are two ``dask worker`` processes of ``--separate-nworkers`` workers each.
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


def comparable(value: Any) -> Any:
    """A bag's result without its timings (``timing``, ``wall_time_s``), recursively."""
    if isinstance(value, dict):
        return {k: comparable(v) for k, v in value.items() if k not in ("timing", "wall_time_s")}
    if isinstance(value, list):
        return [comparable(v) for v in value]
    return value


def run_config(name: str, bags: list[str], method: str, *, workers: int, scheduler: str | None = None) -> tuple[dict, list]:
    """Estimate every bag on one configuration; its row and the results."""
    from irld_ros.bags.estimate import estimate_bag
    from irld_ros.experiments.fleet import fleet_map

    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    run = fleet_map(functools.partial(estimate_bag, method=method), bags, scheduler=scheduler, workers=workers, desc=name)
    total = time.perf_counter() - t0
    results = run.values(label=str)
    row = {
        "config": name,
        "workers": run.workers,
        "where": "separate" if scheduler else run.where,
        "bags": len(bags),
        "wall_s": run.wall_s,
        "start_s": total - run.wall_s,
        "s_per_bag": run.wall_s / len(bags),
        "fit_s_sum": sum(r["timing"]["fit_s"] for r in results),
        "read_s_sum": sum(r["timing"]["read_s"] for r in results),
        "task_s_per_bag": sum(r["timing"]["total_s"] for r in results) / len(bags),
        "busy": sum(r["timing"]["total_s"] for r in results) / (run.workers * run.wall_s),
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
    }
    return row, results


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
    method = args.method
    from irld_ros.experiments.fleet import fleet_map

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_fleet_") as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        tasks = [(seed, args.demos, str(tmp / f"person_{seed:04d}.mcap")) for seed in range(args.bags)]
        bags = fleet_map(simulate, tasks, workers=2, desc="simulate").values()
        print(f"{args.bags} bags of {args.demos} episodes simulated in {time.perf_counter() - t0:.1f} s", flush=True)
        reference = None
        configs: list[tuple[str, int]] = [("local-1", 1), ("local-2", 2)]
        for name, workers in configs:
            row, results = run_config(name, bags, method, workers=workers)
            reference = reference or [comparable(r) for r in results]
            row["same"] = [comparable(r) for r in results] == reference
            rows.append(row)
        for nworkers in map(int, args.separate_nworkers):
            procs, address = separate_cluster(tmp, 2, nworkers)
            try:
                row, results = run_config(f"separate-2x{nworkers}", bags, method, workers=2 * nworkers, scheduler=address)
                row["same"] = [comparable(r) for r in results] == reference
                rows.append(row)
            finally:
                stop(procs)
    base = rows[0]["wall_s"]
    print(
        f"\n{'config':<14} {'workers':>7} {'bags':>5} {'start s':>8} {'wall s':>8} {'s/bag':>7} {'speed-up':>8}"
        f" {'task s/bag':>10} {'busy':>5} {'load':>10} {'same':>5}"
    )
    for r in rows:
        r["speedup"] = base / r["wall_s"]
        load = f"{r['load_before']:.1f}->{r['load_after']:.1f}"
        print(
            f"{r['config']:<14} {r['workers']:>7} {r['bags']:>5} {r['start_s']:8.1f} {r['wall_s']:8.1f} {r['s_per_bag']:7.3f}"
            f" {r['speedup']:8.2f} {r['task_s_per_bag']:10.3f} {r['busy']:5.2f} {load:>10} {str(r['same']):>5}"
        )
    machine = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "processor": platform.processor(),
    }
    settings = {"bags": args.bags, "demos": args.demos, "method": method, "separate_nworkers": [int(n) for n in args.separate_nworkers]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine, "settings": settings, "fleet": rows}, indent=1))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
