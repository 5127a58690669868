"""Bag benchmarks: offline ``irld-ros estimate`` time per sample bag and method, and the
replay rate achievable as a multiple of real time.

Usage::

    python benchmarks/bench_bags.py [--methods mle,ed,serd] [--out benchmarks/bench_bags.json]

Estimate: ``irld_ros.bags.estimate.estimate_bag`` with the CLI's defaults (Laplace
uncertainty), timed as read (bag -> transitions) and fit.  Replay: each bag is played
with ``--rate inf`` (as fast as possible) into ``irld-ros record --inputs`` (a separate
process); the achieved speed is bag seconds / wall seconds and "delivered" is how many
of the bag's messages the recorder got (reliable keep-last QoS: a publisher far ahead of
its subscriber overwrites its history).  Also at ``--rate 1000``, ``300`` and ``100``
into the recorder, and at ``inf`` with no subscriber at all.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BAGS = ("designed", "random", "unreachable")


def bench_estimate(bag: Path, method: str) -> dict:
    """Seconds to read and to fit one bag with one method (CLI defaults)."""
    from irld_ros.bags.estimate import estimate_bag

    t0 = time.perf_counter()
    result = estimate_bag(bag, method)
    total = time.perf_counter() - t0
    m = result["metrics"] or {}
    return {
        "bag": bag.stem,
        "method": method,
        "transitions": result["data"]["transitions"],
        "read_s": result["timing"]["read_s"],
        "fit_s": result["timing"]["fit_s"],
        "total_s": total,
        "iterations": result["estimate"]["iterations"],
        "converged": result["estimate"]["converged"],
        "dyn_err_unobserved": (m.get("dynamics_error") or {}).get("unobserved"),
    }


_BOOT = "import sys, irld_ros.cli as c; c.COMMANDS = ('simulate', 'estimate', 'replay', 'record'); sys.exit(c.main(sys.argv[1:]))"


def _cli(*args: str) -> list[str]:
    """``irld-ros ARGS`` through ``irld_ros.cli.main``, registering only the bag subcommands
    (other subcommands' registration may import heavy packages such as torch)."""
    return [sys.executable, "-c", _BOOT, *args]


def bench_replay(bag: Path, rate: str, *, subscriber: bool) -> dict:
    """Replay one bag at ``rate`` (optionally into a recorder); achieved speed and delivery."""
    from irld_ros.bags import BagReader

    total = BagReader(bag).message_count
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        rec = None
        if subscriber:
            rec = subprocess.Popen(
                _cli("record", "--out", f"{tmp}/rec", "--inputs", "--prefix", "", "--quiet"),
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        try:
            args = ["replay", str(bag), "--rate", rate, "--quiet"] + (["--wait-for-subscribers", "30"] if subscriber else [])
            out = subprocess.run(_cli(*args), env=env, capture_output=True, text=True, timeout=600, check=True).stdout
        finally:
            if rec is not None:
                time.sleep(1.0)
                rec.send_signal(signal.SIGINT)
                rec_out, _ = rec.communicate(timeout=60)
    match = re.search(r"replayed (\d+) messages .*\(([\d.]+) s of bag time\) in ([\d.]+) s", out)
    if match is None:
        raise RuntimeError(f"unexpected replay output: {out!r}")
    sent, bag_s, wall_s = int(match.group(1)), float(match.group(2)), float(match.group(3))
    delivered = None
    if rec is not None:
        m = re.search(r"recorded (\d+) messages", rec_out)
        delivered = int(m.group(1)) if m else 0
    return {
        "bag": bag.stem,
        "rate": rate,
        "subscriber": subscriber,
        "messages": sent,
        "bag_messages": total,
        "delivered": delivered,
        "bag_s": bag_s,
        "wall_s": wall_s,
        "speed": bag_s / wall_s if wall_s else None,
    }


def markdown(estimates: list[dict], replays: list[dict]) -> str:
    """The two tables as Markdown (for docs/bags.md)."""
    lines = [
        "| bag | method | transitions | read s | fit s | total s | iterations | converged | dyn. TV unobserved |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in estimates:
        tv = "-" if r["dyn_err_unobserved"] is None else f"{r['dyn_err_unobserved']:.3f}"
        lines.append(
            f"| {r['bag']} | {r['method']} | {r['transitions']} | {r['read_s']:.2f} | {r['fit_s']:.2f} | {r['total_s']:.2f} | {r['iterations']} | {r['converged']} | {tv} |"
        )
    if replays:
        lines += [
            "",
            "| bag | --rate | subscriber | sent | delivered | bag s | wall s | x real time |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in replays:
            lines.append(
                f"| {r['bag']} | {r['rate']} | {'record' if r['subscriber'] else 'none'} | {r['messages']} | {'-' if r['delivered'] is None else r['delivered']} | {r['bag_s']:.1f} | {r['wall_s']:.2f} | {r['speed']:.0f} |"
            )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The flags; a bad value is one sentence and exit code 2 before any work."""
    from irld_ros.commands.flags import NameList, OneLineParser, OutputPath
    from irld_ros.core.config import METHODS

    parser = OneLineParser(prog="benchmarks/bench_bags.py", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--methods", type=NameList(METHODS, "method"), default="mle,ed,serd", help="comma-separated estimate methods (default: mle,ed,serd)"
    )
    parser.add_argument("--out", type=OutputPath("JSON", is_file=True), default=ROOT / "benchmarks" / "bench_bags.json", help="JSON output")
    parser.add_argument("--skip-replay", action="store_true", help="only the estimate timings")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks, print the tables, write the JSON."""
    args = build_parser().parse_args(argv)
    bags = [ROOT / "bags" / f"{b}.mcap" for b in BAGS]
    estimates = []
    print(
        f"{'bag':<12} {'method':<7} {'transitions':>11} {'read s':>7} {'fit s':>8} {'total s':>8} {'iters':>6} {'conv':>5} {'TV unobs':>8}"
    )
    for bag in bags:
        for method in args.methods:
            r = bench_estimate(bag, method)
            estimates.append(r)
            tv = "-" if r["dyn_err_unobserved"] is None else f"{r['dyn_err_unobserved']:.3f}"
            print(
                f"{r['bag']:<12} {method:<7} {r['transitions']:>11} {r['read_s']:7.3f} {r['fit_s']:8.2f} {r['total_s']:8.2f} {r['iterations']:>6} {str(r['converged']):>5} {tv:>8}",
                flush=True,
            )
    replays = []
    if not args.skip_replay:
        print(f"\n{'bag':<12} {'rate':>5} {'subscriber':>10} {'sent':>5} {'delivered':>9} {'bag s':>6} {'wall s':>7} {'x real time':>11}")
        for bag in bags:
            for rate, sub in (("inf", False), ("inf", True), ("1000", True), ("300", True), ("100", True)):
                r = bench_replay(bag, rate, subscriber=sub)
                replays.append(r)
                print(
                    f"{r['bag']:<12} {rate:>5} {str(sub):>10} {r['messages']:>5} {str(r['delivered']):>9} {r['bag_s']:6.1f} {r['wall_s']:7.2f} {r['speed']:11.1f}",
                    flush=True,
                )
    machine = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "processor": platform.processor(),
    }
    if args.skip_replay and args.out.exists():  # keep the replay results that were not rerun
        replays = json.loads(args.out.read_text()).get("replay", [])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine, "estimate": estimates, "replay": replays}, indent=1))
    print(f"\nwrote {args.out}\n")
    print(markdown(estimates, replays))
    return 0


if __name__ == "__main__":
    sys.exit(main())
