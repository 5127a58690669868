"""What trust under trackers costs: the default ED fit at 64^2 with actions, pose-only and from
noisy poses (the noise told, and estimated as the node and ``irld-ros estimate`` do by default),
and a warm update at 128^2, through the one fit entry (``fit_dynamics``).

It uses only the fit entry's long-standing arguments, so the same script times an older
checkout side by side (``PYTHONPATH=<other checkout> python benchmarks/bench_trust.py
--label before``): run both labels in one session, alternating, and compare the medians.

    python benchmarks/bench_trust.py --label now [--repeats 3] [--out benchmarks/results]
    python benchmarks/bench_trust.py --summarise before,now   # runs labelled before_1, now_1, before_2, ...
    python benchmarks/bench_trust.py --estep --label now_1    # only pose_chains and one E-step at 1024^2
    python benchmarks/bench_trust.py --without-estimated-noise --label old_1   # a checkout before estimate_pose_noise

Prints a table and writes ``trust_<label>.json`` (wall and CPU seconds, the load); ``--summarise``
writes the medians over alternating runs to ``trust.json`` and ``trust.md`` (``--name``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import UNOBSERVED_ACTION, Transitions, empty_transitions, simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.fit import fit_dynamics
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.gridworld import TileMap
from irld_ros.core.maps.thesis import random_tile_map
from irld_ros.core.observation import NoisyEpisode

BETA, GAMMA, LENGTH = 5.0, 0.9, 30


def make_map(n: int) -> TileMap:
    """bench_core's map: a clustered random n x n land / pit map."""
    return random_tile_map(np.random.default_rng(0), shape=(n, n), n_goals=max(2, n // 8), n_starts=max(8, n))


def demos(tile_map: TileMap, episodes: int, seed: int = 1) -> Transitions:
    sim = simulate_demos(
        tile_map, true_dynamics(tile_map), beta=BETA, gamma=GAMMA, n_demos=episodes, length=LENGTH, rng=np.random.default_rng(seed)
    )
    return sim.transitions


def noisy(tile_map: TileMap, data: Transitions, noise: float) -> list[NoisyEpisode]:
    n = tile_map.shape[0]
    rng, out = np.random.default_rng(7), []
    for e in np.unique(data.episode):
        rows = np.flatnonzero(data.episode == e)
        r, c = np.divmod(np.append(data.s[rows], data.s_next[rows[-1]]), n)
        centres = np.stack([c + 0.5, n - 1 - r + 0.5], axis=1)
        out.append(NoisyEpisode(centres + rng.normal(0.0, noise, centres.shape), data.a[rows]))
    return out


CPU_SECONDS: dict[int, float] = {}
"""The CPU seconds (this process, all threads) of each :func:`median_seconds` call's median run."""


def median_seconds(fn, repeats: int) -> float:
    """Median wall seconds of ``repeats`` calls; their median CPU seconds go to :data:`CPU_SECONDS`
    (on shared, loaded cores the CPU time moves far less than the wall time)."""
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU_SECONDS[len(CPU_SECONDS)] = statistics.median(cpu)
    return statistics.median(times)


def walks(tile_map: TileMap, episodes: int, noise: float, seed: int = 3) -> list[NoisyEpisode]:
    """Random walks of LENGTH moves (no fit needed to draw them), observed with ``noise`` cells of pose noise."""
    from irld_ros.core.gridworld import successors

    succ, (n, _) = successors(tile_map), tile_map.shape
    rng, out = np.random.default_rng(seed), []
    for _ in range(episodes):
        s = [int(rng.integers(tile_map.n_states))]
        actions = rng.integers(0, 5, size=LENGTH)
        for a in actions:
            s.append(int(succ[s[-1], a]))
        r, c = np.divmod(np.array(s), n)
        centres = np.stack([c + 0.5, n - 1 - r + 0.5], axis=1)
        out.append(NoisyEpisode(centres + rng.normal(0.0, noise, centres.shape), actions))
    return out


def estep_rows(repeats: int, n: int = 1024, episodes: int = 100) -> list[dict]:
    """One E-step (``observation.e_step`` under the true dynamics and a uniform policy) and the
    candidate structure (``pose_chains``) at n^2 for random walks with 0.3 cells of noise."""
    from irld_ros.core.observation import e_step, pose_chains

    tile_map = make_map(n)
    eps = walks(tile_map, episodes, 0.3)
    geometry = GridGeometry(n, n)
    probs, pi = true_dynamics(tile_map), np.full((tile_map.n_states, 5), 0.2)
    chains = pose_chains(eps, tile_map=tile_map, geometry=geometry, pose_noise_std=0.3)
    e_step(chains, tile_map=tile_map, probs=probs, pi=pi)  # compiled code loaded, first-touch pages
    return [
        {
            "row": f"pose_chains {n}^2, {episodes} episodes",
            "seconds": median_seconds(lambda: pose_chains(eps, tile_map=tile_map, geometry=geometry, pose_noise_std=0.3), repeats),
        },
        {
            "row": f"one E-step {n}^2, {episodes} episodes",
            "seconds": median_seconds(lambda: e_step(chains, tile_map=tile_map, probs=probs, pi=pi), repeats),
        },
    ]


def rows(repeats: int, estimated_noise: bool = True) -> list[dict]:
    """The fit rows; ``estimated_noise`` False leaves out the one an older checkout cannot run
    (``fit_dynamics`` before ``estimate_pose_noise``)."""
    config = EstimatorConfig()
    m64 = make_map(64)
    d64 = demos(m64, 100)
    pose_only = Transitions(d64.s, np.full(d64.a.shape, UNOBSERVED_ACTION), d64.s_next, d64.episode, d64.weight)
    episodes = noisy(m64, d64, 0.3)
    geometry = GridGeometry(64, 64)
    out = [
        {"row": "fit 64^2, exact + actions", "seconds": median_seconds(lambda: fit_dynamics(m64, config, d64), repeats)},
        {"row": "fit 64^2, pose-only", "seconds": median_seconds(lambda: fit_dynamics(m64, config, pose_only), repeats)},
        {
            "row": "fit 64^2, poses with 0.3 cell noise (told)",
            "seconds": median_seconds(
                lambda: fit_dynamics(m64, config, empty_transitions(), pose_episodes=episodes, geometry=geometry, pose_noise_std=0.3),
                repeats,
            ),
        },
    ]
    if estimated_noise:
        out.append(
            {
                "row": "fit 64^2, poses with 0.3 cell noise (estimated)",
                "seconds": median_seconds(
                    lambda: fit_dynamics(
                        m64, config, empty_transitions(), pose_episodes=episodes, geometry=geometry, estimate_pose_noise=True
                    ),
                    repeats,
                ),
            }
        )
    m128 = make_map(128)
    d128 = demos(m128, 200)
    keep = d128.episode < d128.episode.max()  # all but the last episode, then the update adds it
    first = Transitions(d128.s[keep], d128.a[keep], d128.s_next[keep], d128.episode[keep], d128.weight[keep])
    _, previous = fit_dynamics(m128, config, first)
    out.append(
        {
            "row": "warm update 128^2, one more episode, exact + actions",
            "seconds": median_seconds(lambda: fit_dynamics(m128, config, d128, warm_start=previous), repeats),
        }
    )
    return out


def summarise(directory: Path, labels: list[str], out: Path) -> str:
    """Medians over the alternating runs ``trust_<label>_<i>.json`` of each label in
    ``directory``: written to ``out`` (JSON) and returned as a markdown table."""
    runs = {label: [json.loads(f.read_text()) for f in sorted(directory.glob(f"trust_{label}_*.json"))] for label in labels}
    names: list[str] = []  # every row of any label, in the order first seen; rows matched by name
    for row in (r["row"] for records in runs.values() for rec in records for r in rec["rows"]):
        names += [] if row in names else [row]
    table: dict[str, dict] = {}
    for label, records in runs.items():
        by_name = [{r["row"]: r for r in rec["rows"]} for rec in records]
        table[label] = {
            "runs": len(records),
            "load_1min": [r.get("load_1min") for r in records],
            "each": [rec["rows"] for rec in records],
            "rows": {
                name: {key: statistics.median(rows[name][key] for rows in by_name) for key in ("seconds", "cpu_seconds")}
                for name in names
                if by_name and all(name in rows for rows in by_name)
            },
        }
    out.write_text(json.dumps(table, indent=2))
    head = " | ".join(f"{label} wall s (CPU s)" for label in labels)
    lines = [f"| row | {head} |", "|---|" + "---|" * len(labels)]
    for name in names:
        cells = " | ".join(
            f"{table[label]['rows'][name]['seconds']:.2f} ({table[label]['rows'][name]['cpu_seconds']:.2f})"
            if name in table[label]["rows"]
            else "-"
            for label in labels
        )
        lines.append(f"| {name} | {cells} |")
    loads = "; ".join(f"{label}: {', '.join(f'{x:.1f}' for x in table[label]['load_1min'] if x is not None)}" for label in labels)
    return (
        "\n".join(lines)
        + f"\n\nMedians of {', '.join(str(table[label]['runs']) for label in labels)} alternating runs; 1-minute load at each run's end: {loads}.\n"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--label", default="now")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    p.add_argument("--name", default="trust", help="--summarise writes NAME.json and NAME.md (default trust)")
    p.add_argument("--estep", action="store_true", help="only the E-step rows at 1024^2 (pose_chains, one e_step)")
    p.add_argument(
        "--without-estimated-noise",
        action="store_true",
        help="leave out the estimated-noise row (a checkout before estimate_pose_noise, e.g. c2a3263)",
    )
    p.add_argument(
        "--summarise", metavar="LABELS", help="comma-separated labels: the medians of runs trust_<label>_<i>.json in --out, to trust.json"
    )
    args = p.parse_args()
    if args.summarise:
        text = summarise(args.out, args.summarise.split(","), args.out / f"{args.name}.json")
        (args.out / f"{args.name}.md").write_text(
            f"# What trust under trackers costs (bench_trust.py --summarise {args.summarise})\n\n{text}"
        )
        print(text)
        return 0
    table = estep_rows(args.repeats) if args.estep else rows(args.repeats, not args.without_estimated_noise)
    for i, r in enumerate(table):
        r["cpu_seconds"] = CPU_SECONDS[i]
    print(f"{'row':<52} {'median s':>9} {'CPU s':>7}   ({args.label}, {args.repeats} repeats, load {os.getloadavg()[0]:.1f})")
    for r in table:
        print(f"{r['row']:<52} {r['seconds']:9.3f} {r['cpu_seconds']:7.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"label": args.label, "repeats": args.repeats, "load_1min": os.getloadavg()[0], "rows": table}
    (args.out / f"trust_{args.label}.json").write_text(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
