"""A warm ED update at a large size, side by side for several checkouts of the package.

Each run is one fresh process (``bench_core.online_child``: the cold fit of ``first``
episodes on an n x n map of bench_core, then ``rounds`` warm updates, each after one
more episode), started in the checkout's root with ``PYTHONPATH`` set to it (the child
checks that it imported that checkout's ``irld_ros``), so the checkouts run the same
benchmark code on the same data.  The checkouts alternate (a, b, a, b, ...) so that a
change in the machine's load falls on both.

    python benchmarks/bench_warm_update.py now=. before=/tmp/before [--n 1024] [--runs 2] [--out FILE]

Prints a table (per checkout: the median over its runs of each run's median update, the
iterations, the peak RSS) and writes the runs to ``--out`` as JSON (default
``benchmarks/results/warm_update_<n>.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

CHILD = """
import json, sys
from pathlib import Path
sys.path.insert(1, {bench!r})
import bench_core, irld_ros
package = Path(irld_ros.__file__).resolve().parent
assert package == Path({root!r}) / "irld_ros", f"imported {{package}}, not the checkout's"
print("RESULT " + json.dumps(bench_core.online_child({n}, {first}, 1, {rounds}) | {{"package": str(package)}}))
"""


def one_run(root: Path, n: int, first: int, rounds: int) -> dict:
    """``bench_core.online_child`` in a fresh process on the package at ``root``."""
    env = dict(os.environ, PYTHONPATH=str(root))
    code = CHILD.format(bench=str(HERE), root=str(root), n=n, first=first, rounds=rounds)
    # run in the checkout: ``python -c`` puts the working directory first on sys.path, ahead of PYTHONPATH
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, check=True).stdout
    (line,) = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
    return json.loads(line.removeprefix("RESULT "))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkouts", nargs="+", metavar="LABEL=PATH", help="a label and the root of a checkout (its irld_ros/ is imported)")
    p.add_argument("--n", type=int, default=1024, help="map side (default 1024)")
    p.add_argument("--runs", type=int, default=2, help="runs per checkout (default 2)")
    p.add_argument("--rounds", type=int, default=2, help="warm updates per run (default 2)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    checkouts = dict(c.split("=", 1) for c in args.checkouts)
    first = max(1, 100 * args.n * args.n // 4096)  # bench_core's density: 100 episodes per 4096 cells
    runs = []
    for i in range(args.runs):
        for label, root in checkouts.items():
            run = one_run(Path(root).resolve(), args.n, first, args.rounds) | {"checkout": label, "run": i}
            runs.append(run)
            print(f"{label} run {i}: updates {[round(u['seconds'], 3) for u in run['updates']]} s", flush=True)
    print(f"\n{'checkout':<12} {'update s (median)':>18} {'CPU s':>6} {'runs':>22} {'iterations':>11} {'Krylov':>10} {'peak RSS MB':>12}")
    summary = {}
    for label in checkouts:
        mine = [r for r in runs if r["checkout"] == label]
        summary[label] = statistics.median(r["seconds"] for r in mine)
        its = sorted({u["iterations"] for r in mine for u in r["updates"]})
        krylov = sorted({u.get("krylov_iterations") for r in mine for u in r["updates"]}, key=str)
        cpu = statistics.median(r["cpu_seconds"] for r in mine)
        print(
            f"{label:<12} {summary[label]:18.3f} {cpu:6.2f} {str([round(r['seconds'], 2) for r in mine]):>22} {str(its):>11} "
            f"{str(krylov):>10} {max(r['peak_rss_mb'] for r in mine):12.0f}"
        )
    out = args.out or HERE / "results" / f"warm_update_{args.n}.json"
    record = {
        "what": f"warm ED update after one new episode at {args.n}^2 (bench_core.online_child({args.n}, {first}, 1, {args.rounds})), "
        "one fresh process per run, the checkouts alternating; seconds = the median over runs of each run's median update",
        "checkouts": checkouts,
        "median_seconds": summary,
        "load_1min_at_end": os.getloadavg()[0],
        "runs": runs,
    }
    out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
