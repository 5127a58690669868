"""numpy against the compiled kernels (irld_ros.core.kernels), side by side: bench_core's ``--kernels`` rows.

Each row runs the numpy path and the compiled path in turn on the same problem in this run
(fits: each in a fresh process, the two paths alternating), so the two share the machine's
load; the compiled path's compilation cache is warmed first (``python -m
irld_ros.core.kernels --warm``) and the fit processes load it like the node does.  Rows:

- one soft Bellman backup (lse) at 64^2 and 256^2: numpy (``q_values`` then ``soft``) and the
  fused compiled backup (``soft_backup``), against the streamed bound of bench_core's
  ``backup_bytes`` at the copy bandwidth of this run;
- a full ED fit (Laplace) at 64^2 whose episodes draw their task from 5 reward maps vs one
  task (bench_core's ``task_fit_child``), per path;
- a full ED fit with uncertainty at 1024^2 (100 episodes per 4096 cells), per path;
- with ``large``: a warm update after one new episode at 1024^2 (bench_core's ``online_child``), per path.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

PATHS = ("numpy", "numba")


def in_path(path: str, name: str, *args: Any) -> dict:
    """``bench_core.<name>(*args)`` with ``path`` the process default of every kernel (a fresh process)."""
    import bench_core

    from irld_ros.core.planning import use_kernels

    with use_kernels(path):
        t0 = time.perf_counter()
        from irld_ros.core.planning import compiled_kernels

        if compiled_kernels(path) is not None:
            compiled_kernels(path).warm()  # loads the cache, as a node's first update would
        load_s = time.perf_counter() - t0
        row = getattr(bench_core, name)(*args)
    return {"kernels": path, "cache_load_s": load_s, **row}


def backup_rows(sizes: tuple[int, ...], bandwidth: float, make_map: Any, repeats: int = 300) -> list[dict]:
    """One lse backup by each path at each size, best of ``repeats`` (alternating), with the streamed bound."""
    from bench_core import BETA, GAMMA, backup_bytes, timed

    from irld_ros.core.dynamics import state_outcome_probs, true_dynamics
    from irld_ros.core.gridworld import successors
    from irld_ros.core.planning import BellmanKernel

    rows = []
    for n in sizes:
        m = make_map(n)
        P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
        ref = BellmanKernel.from_model(m.reward_of_state, P, successors(m), GAMMA, kernels="numpy")
        jit = BellmanKernel.from_model(m.reward_of_state, P, successors(m), GAMMA, kernels="numba")
        V = np.random.default_rng(0).random(n * n)
        V_ref, pi_ref = ref.soft(ref.q_values(V), BETA, "lse")
        _, V_jit, pi_jit = jit.soft_backup(V, None, BETA, "lse")
        runs = {
            "numpy": lambda ref=ref, V=V: ref.soft(ref.q_values(V), BETA, "lse"),
            "numba": lambda jit=jit, V=V: jit.soft_backup(V, None, BETA, "lse"),
        }
        best = {"numpy": np.inf, "numba": np.inf}
        for _ in range(max(20, repeats * 4096 // (n * n))):
            for path, run in runs.items():
                best[path] = min(best[path], timed(run)[1])
        bound = backup_bytes(n * n)["streamed"] / (bandwidth * 1e9)
        rows.append(
            {
                "cells": n * n,
                "numpy_us": best["numpy"] * 1e6,
                "compiled_us": best["numba"] * 1e6,
                "speedup": best["numpy"] / best["numba"],
                "bound_streamed_us": bound * 1e6,
                "numpy_x_bound": best["numpy"] / bound,
                "compiled_x_bound": best["numba"] / bound,
                "max_rel_diff_V": float(np.max(np.abs(V_jit - V_ref)) / np.max(np.abs(V_ref))),
                "max_abs_diff_pi": float(np.max(np.abs(pi_jit - pi_ref))),
            }
        )
    return rows


def task_fit_rows(n: int, episodes: int, isolated: Any) -> list[dict]:
    """A full ED fit of 5 tasks and of one task at n x n per path, each in its own process, alternating."""
    rows = []
    for T in (1, 5):
        for path in PATHS:
            rows.append(isolated(in_path, path, "task_fit_child", n, T, episodes, False))
    for row in rows:
        one = next(r for r in rows if r["kernels"] == row["kernels"] and r["tasks"] == 1)
        row["ratio_to_one_task"] = row["seconds"] / one["seconds"]
        numpy_row = next(r for r in rows if r["kernels"] == "numpy" and r["tasks"] == row["tasks"])
        row["speedup"] = numpy_row["seconds"] / row["seconds"]
    return rows


def fit_rows(n: int, isolated: Any) -> list[dict]:
    """A full ED fit with uncertainty at n x n (100 episodes per 4096 cells) per path, each in its own process."""
    rows = [isolated(in_path, path, "fit_child", n, 100 * n * n // 4096) for path in PATHS]
    for row in rows:
        row["speedup"] = rows[0]["seconds"] / row["seconds"]
        row.pop("information_share", None)
    return rows


def warm_update_rows(n: int, isolated: Any, rounds: int = 2) -> list[dict]:
    """Warm updates after one new episode at n x n per path (median of ``rounds``), each path in its own process."""
    rows = [isolated(in_path, path, "online_child", n, max(1, 100 * n * n // 4096), 1, rounds) for path in PATHS]
    for row in rows:
        row["speedup"] = rows[0]["seconds"] / row["seconds"]
    return rows


BACKUP_KEYS = ["cells", "numpy_us", "compiled_us", "speedup", "bound_streamed_us", "numpy_x_bound", "compiled_x_bound", "max_rel_diff_V"]
TASK_KEYS = ["kernels", "tasks", "cells", "seconds", "evaluations", "ms_per_evaluation", "ratio_to_one_task", "speedup", "cache_load_s"]
FIT_KEYS = ["kernels", "cells", "transitions", "seconds", "cpu_seconds", "iterations", "peak_rss_mb", "speedup", "cache_load_s"]
UPDATE_KEYS = ["kernels", "cells", "seconds", "cpu_seconds", "speedup", "cache_load_s"]


def markdown(results: dict) -> str:
    """The kernels section of the report: the rows as tables, the issue's targets beside them."""

    def table(rows: list[dict], keys: list[str]) -> str:
        out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        for r in rows:
            out.append("| " + " | ".join(f"{r.get(k):.4g}" if isinstance(r.get(k), float) else str(r.get(k)) for k in keys) + " |")
        return "\n".join(out) + "\n"

    m = results["machine"]
    parts = [
        "# numpy against the compiled kernels\n",
        "Generated by `python benchmarks/bench_core.py --kernels` (raw numbers in `benchmarks/results/core_kernels.json`); "
        "both paths side by side in one run, fits each in a fresh process.\n",
        f"Machine: {m.get('cpu')} ({m.get('cpus')} cores; SIMD {', '.join(m.get('simd', []))}), copy bandwidth "
        f"{m.get('copy_bandwidth_gb_s', 0):.1f} GB/s, load average at the start {m.get('load_average_1_5_15')} and at the end "
        f"{m.get('load_average_at_end')} (shared machine), numba {m.get('numba')}; run started {m.get('started_utc')} UTC.\n",
        "## One soft Bellman backup (lse) vs the streamed bound (72 B/state)\n",
        table(results["kernel_backup"], BACKUP_KEYS),
        "## Full ED fit (Laplace) at 64^2: 5 tasks vs one task\n",
        table(results["kernel_task_fit"], TASK_KEYS),
        "## Full ED fit with uncertainty at 1024^2\n",
        table(results["kernel_fit"], FIT_KEYS),
    ]
    if results.get("kernel_warm_update"):
        parts += ["## Warm update after one new episode at 1024^2\n", table(results["kernel_warm_update"], UPDATE_KEYS)]
    return "\n".join(parts)
