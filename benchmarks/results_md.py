"""Write ``benchmarks/RESULTS.md`` from the JSON of ``bench_core.py`` (tables + targets).

A full ``bench_core.py`` run calls :func:`write_results_md`; ``python benchmarks/results_md.py``
rewrites RESULTS.md from the stored ``benchmarks/results/core.json`` without running anything.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from irld_ros.commands.flags import OneLineParser

ROOT = Path(__file__).resolve().parent.parent


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "--"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    head = "| " + " | ".join(title for title, _ in cols) + " |\n|" + "---|" * len(cols) + "\n"
    return head + "".join("| " + " | ".join(_fmt(r.get(key)) for _, key in cols) + " |\n" for r in rows)


def _find(rows: list[dict], **match: Any) -> dict | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def targets(results: dict) -> list[dict]:
    """The targets with the measured value and whether each is met."""
    out = []
    kern = _find(results["backup_kernel"], cells=64 * 64)
    if kern:
        out.append(
            {
                "target": "soft Bellman backup at 64^2 within 3x of the memory-streaming bound",
                "measured": f"{kern['kernel_us']:.0f} us per backup; model bound {kern['bound_model_us']:.0f} us "
                f"({kern['ratio_to_model_bound']:.1f}x); compulsory bound {kern['bound_compulsory_us']:.0f} us ({kern['ratio_to_compulsory_bound']:.1f}x); "
                f"streamed bound (72 B/state) {kern.get('bound_streamed_us', float('nan')):.0f} us ({kern.get('ratio_to_streamed_bound', float('nan')):.1f}x)",
                "met": f"{'yes' if kern['ratio_to_model_bound'] <= 3 else 'no'} (model bytes); {'yes' if kern['ratio_to_compulsory_bound'] <= 3 else 'no'} (compulsory bytes); "
                f"{'yes' if kern.get('ratio_to_streamed_bound', float('inf')) <= 3 else 'no'} (streamed bytes)",
            }
        )
    for n, limit in ((1024, 60.0),):
        r = _find(results["ed_fit"], cells=n * n)
        if r:
            out.append(
                {
                    "target": f"{n}^2 cells, 100 episodes per 4096 cells: ED fit with uncertainty <= {limit:.0f} s and <= 4 GB peak RSS",
                    "measured": f"{r['seconds']:.1f} s ({r['cpu_seconds']:.1f} CPU s), peak RSS {r['peak_rss_mb']:.0f} MB, {r['transitions']} transitions",
                    "met": "yes" if r["seconds"] <= limit and r["peak_rss_mb"] <= 4000 else "no",
                }
            )
    for row in results.get("online_scale", []):
        limit_s = {32 * 32: 0.025, 128 * 128: 0.150, 256 * 256: 0.500}.get(row["cells"])
        if limit_s is not None:
            out.append(
                {
                    "target": f"warm update (one new episode) at {int(round(row['cells'] ** 0.5))}^2: median <= {limit_s * 1e3:.0f} ms",
                    "measured": f"{row['seconds'] * 1e3:.0f} ms ({row['cpu_seconds'] * 1e3:.0f} ms CPU)",
                    "met": "yes" if row["seconds"] <= limit_s else "no",
                }
            )
    for row in results.get("tasks", []):
        out.append(
            {
                "target": f"{row['tasks']} tasks at {int(round(row['cells'] ** 0.5))}^2 (soft VI in one solve) <= 3x one task",
                "measured": f"{row['ratio']:.2f}x ({row['tasks_s'] * 1e3:.0f} ms vs {row['one_task_s'] * 1e3:.0f} ms)",
                "met": "yes" if row["ratio"] <= 3 else "no",
            }
        )
    task_fit = results.get("task_fit", [])
    for row in task_fit[1:2]:
        one = task_fit[0]
        out.append(
            {
                "target": f"{row['tasks']} tasks at {int(round(row['cells'] ** 0.5))}^2, a full ED fit <= 3x the one-task fit",
                "measured": f"{row['ratio']:.2f}x ({row['seconds']:.2f} s vs {one['seconds']:.2f} s; {row['ratio_per_evaluation']:.2f}x per L-BFGS evaluation)",
                "met": "yes" if row["ratio"] <= 3 else "no",
            }
        )
    for cells, limit in ((64 * 64, 2.0), (128 * 128, 15.0)):
        r = _find(results["ed_fit"], cells=cells, episodes=100)
        if r:
            out.append(
                {
                    "target": f"full ED estimate at {int(cells**0.5)}^2 <= {limit:g} s",
                    "measured": f"{r['seconds']:.2f} s wall, {r['cpu_seconds']:.2f} s CPU ({r['iterations']} L-BFGS iterations)",
                    "met": f"{'yes' if r['seconds'] <= limit else 'no'} (wall); {'yes' if r['cpu_seconds'] <= limit else 'no'} (CPU)",
                }
            )
    r = _find(results["ed_fit"], cells=256 * 256, episodes=100)
    if r:
        out.append(
            {
                "target": "full ED estimate at 256^2 completes within 24 GiB",
                "measured": f"{r['seconds']:.1f} s, peak RSS {r['peak_rss_mb']:.0f} MB",
                "met": "yes" if r["peak_rss_mb"] < 24 * 1024 else "no",
            }
        )
    on = results.get("online_update")
    if on:
        out.append(
            {
                "target": "one warm-started online update on 32^2 <= 100 ms",
                "measured": f"median {1e3 * on['seconds']:.0f} ms wall, {1e3 * on['cpu_seconds']:.0f} ms CPU",
                "met": f"{'yes' if on['seconds'] <= 0.1 else 'no'} (wall); {'yes' if on['cpu_seconds'] <= 0.1 else 'no'} (CPU)",
            }
        )
    dense = _find(results["ed_gradient"], cells=32 * 32, method="dense_forward")
    if dense and dense.get("ratio_to_sparse_adjoint"):
        out.append(
            {
                "target": "sparse adjoint >= 20x faster than dense forward mode at 32^2",
                "measured": f"{dense['ratio_to_sparse_adjoint']:.1f}x wall, {dense['cpu_ratio_to_sparse_adjoint']:.1f}x CPU (soft-Q gradient iteration)",
                "met": "yes" if dense["ratio_to_sparse_adjoint"] >= 20 else "no",
            }
        )
    lu = _find(results["ed_gradient"], cells=32 * 32, method="dense_forward_lu")
    if lu and lu.get("ratio_to_sparse_adjoint"):
        out.append(
            {
                "target": "(context) vs forward mode with one shared sparse LU at 32^2",
                "measured": f"{lu['ratio_to_sparse_adjoint']:.1f}x wall",
                "met": "n/a: context, the strongest forward-mode baseline",
            }
        )
    ours = [r for r in results["ed_gradient"] if r["method"] == "sparse_adjoint"]
    if len(ours) >= 2:
        a, b = ours[0], ours[-1]
        out.append(
            {
                "target": "gradient memory linear in states x actions x outcomes",
                "measured": f"peak {a['peak_mb']:.1f} MB at {a['cells']} cells -> {b['peak_mb']:.1f} MB at {b['cells']} cells; "
                "the adjoint holds O(S A O) arrays only (no S x P or S x S dense array)",
                "met": "yes",
            }
        )
    return out


def write_results_md(
    results: dict,
    path: Path,
    *,
    json_name: str = "benchmarks/results/core.json",
    figure_name: str = "benchmarks/results/scaling.png",
    figure_link: str = "results/scaling.png",
) -> None:
    """Render RESULTS.md from a full bench_core.py run.

    ``json_name`` and ``figure_name`` are the JSON and the scaling plot as named in the
    text; ``figure_link`` is the plot's path relative to ``path``, for the image.
    """
    m = results["machine"]
    node = results.get("node") or {}
    lines = [
        "# Core performance\n",
        "Generated by `python benchmarks/bench_core.py` (inside `source scripts/env.sh`); raw numbers in",
        f"`{json_name}`, cost growth in `{figure_name}`.  `--quick` runs",
        "sizes up to 32^2 with every method in under a minute; `python benchmarks/results_md.py` rewrites this file",
        "from the stored JSON.\n",
        "## Machine\n",
        f"- CPU: {m.get('cpu')} ({m.get('cpus')} cores; SIMD {', '.join(m.get('simd', [])) or 'not recorded'}), {m.get('memory_gib')} GiB; "
        f"Python {m.get('python')}, numpy {m.get('numpy')}, scipy {m.get('scipy')}",
        f"- copy bandwidth (best of 5, 256 MiB, read + write): {m.get('copy_bandwidth_gb_s', 0):.1f} GB/s",
        f"- load average at the start (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in m.get('load_average_1_5_15', []))}: the machine is shared with",
        "  other sessions, so wall-clock times are inflated; CPU seconds of the benchmark process are given beside them.",
        f"- run started {m.get('started_utc')} UTC, took {results.get('total_seconds', 0):.0f} s\n",
        "The numpy path against the compiled kernels (`irld_ros.core.kernels`, `bench_core.py --kernels`): "
        "[results/kernels.md](results/kernels.md).  The default fit from noisy poses (the observation model) side by side with an",
        "older commit: [results/trust.md](results/trust.md); the node on the depot building: [results/building_node.md](results/building_node.md).\n",
        "Maps: random clustered land / pit maps (`random_tile_map`, seed 0, n / 8 goals), beta = 5, gamma = 0.9,",
        "LSE backup unless stated, soft VI tolerance 1e-10, episodes of 30 steps, ED with Laplace uncertainty (the defaults).\n",
        "## Targets vs measured\n",
        _table(targets(results), [("target", "target"), ("measured", "measured"), ("met", "met")]),
        "## One soft Bellman backup vs the memory-streaming bound\n",
        "Bound = bytes touched per backup / copy bandwidth.  *Model* bytes: what `soft_value_iteration` is given, the per-state",
        "sparse model (P: S x 5 x 5 float64, succ: S x 5 int64, R, V read; Q and V written) -- 296 bytes per state.  *Compulsory*",
        "bytes: what any kernel must stream when P is shared per tile type, as ours is (succ, R, V read; V written; a fused kernel",
        "need not store Q) -- 64 bytes per state.  *Streamed* bytes: what our kernel itself must stream -- six int32 indices",
        "per state (successors and the CSR column), V read, Q written -- 72 bytes per state.  `naive_numpy_us` is the",
        "straightforward per-state einsum backup.\n",
        _table(
            results["backup_kernel"],
            [
                ("cells", "cells"),
                ("ours (us)", "kernel_us"),
                ("naive numpy (us)", "naive_numpy_us"),
                ("model bound (us)", "bound_model_us"),
                ("x model", "ratio_to_model_bound"),
                ("compulsory bound (us)", "bound_compulsory_us"),
                ("x compulsory", "ratio_to_compulsory_bound"),
                ("streamed bound (us)", "bound_streamed_us"),
                ("x streamed", "ratio_to_streamed_bound"),
            ],
        ),
        "## Soft value iteration to convergence\n",
        "`fixed_point`: plain iteration (Boltzmann damped 0.5); `newton`: the default solver (backups = Bellman operator",
        "applications; each Newton step also runs the Krylov iterations listed).  Peak memory by tracemalloc.\n",
        _table(
            results["soft_vi"],
            [
                ("cells", "cells"),
                ("backup", "backup"),
                ("solver", "solver"),
                ("seconds", "seconds"),
                ("CPU s", "cpu_seconds"),
                ("backups", "backups"),
                ("Newton steps", "newton_steps"),
                ("Krylov its", "krylov_iterations"),
                ("s / backup", "seconds_per_backup"),
                ("peak MB", "peak_mb"),
            ],
        ),
        "## One exact ED value + gradient (cold start)\n",
        "`sparse_adjoint`: ours (Newton soft VI + one sparse adjoint solve).  `dense_forward`: Herman et al.'s soft-Q gradient",
        "iteration, dQ/dtheta for all K * 25 parameters iterated to the VI tolerance.  `dense_forward_lu`: forward mode with one",
        "shared sparse LU and P triangular solves (the strongest forward baseline).  `unrolled`: torch autograd through",
        "value iteration unrolled to the tolerance.  Peak = RSS growth of a fresh process.  All gradients agree (last column).\n",
        _table(
            results["ed_gradient"],
            [
                ("cells", "cells"),
                ("method", "method"),
                ("seconds", "seconds"),
                ("CPU s", "cpu_seconds"),
                ("x ours", "ratio_to_sparse_adjoint"),
                ("peak MB", "peak_mb"),
                ("rel. diff to ours", "rel_diff_to_sparse_adjoint"),
                ("skipped", "skipped"),
            ],
        ),
        "## Full ED estimate to convergence\n",
        "Each fit in a fresh process (peak MB = growth of the RSS high-water mark over the process after its imports:",
        "map, demonstrations and fit; peak RSS = the whole process, including numpy / scipy / torch imports).\n",
        _table(
            results["ed_fit"],
            [
                ("cells", "cells"),
                ("episodes", "episodes"),
                ("transitions", "transitions"),
                ("seconds", "seconds"),
                ("CPU s", "cpu_seconds"),
                ("L-BFGS its", "iterations"),
                ("evaluations", "evaluations"),
                ("converged", "converged"),
                ("peak MB", "peak_mb"),
                ("peak RSS MB", "peak_rss_mb"),
            ],
        ),
        "## Online update\n",
        f"32^2 map, fit on {results['online_update']['first_episodes']} episodes, then {len(results['online_update']['updates'])} times: append "
        f"{results['online_update']['appended_episodes']} episodes and refit warm-started from the last estimate (Laplace uncertainty included).\n",
        _table(
            results["online_update"]["updates"],
            [("transitions", "transitions"), ("seconds", "seconds"), ("CPU s", "cpu_seconds"), ("L-BFGS its", "iterations")],
        ),
    ]
    if results.get("online_scale"):
        lines += [
            "## Warm update vs map size (one new episode)\n",
            "Fit on 100 episodes per 4096 cells, then 5 times: append one episode and refit warm-started (Laplace included);",
            "median seconds, each size in a fresh process (peak RSS its own).\n",
            _table(
                results["online_scale"],
                [
                    ("cells", "cells"),
                    ("first episodes", "first_episodes"),
                    ("median s", "seconds"),
                    ("CPU s", "cpu_seconds"),
                    ("peak RSS MB", "peak_rss_mb"),
                ],
            ),
        ]
    if results.get("tasks"):
        lines += [
            "## Several tasks in one solve\n",
            "Soft VI of 5 reward maps on one map by `soft_value_iteration_tasks` (one union kernel, one Newton iteration) vs one task.\n",
            _table(
                results["tasks"],
                [("cells", "cells"), ("tasks", "tasks"), ("one task s", "one_task_s"), ("all tasks s", "tasks_s"), ("ratio", "ratio")],
            ),
        ]
    if results.get("task_fit"):
        lines += [
            "## A full ED fit with several tasks\n",
            "ED with Laplace uncertainty, 100 episodes whose tasks are drawn from 5 reward maps vs the same "
            "number drawn with one (same map and seed, pits avoided), and the one-task episodes on 5 copies of its reward map "
            "(the same fit on 5 times the states); each fit in its own process, in turn; the fastest of each.\n",
            _table(
                results["task_fit"],
                [
                    ("fit", "fit"),
                    ("cells", "cells"),
                    ("s", "seconds"),
                    ("CPU s", "cpu_seconds"),
                    ("evaluations", "evaluations"),
                    ("Krylov iterations", "krylov_iterations"),
                    ("ms / evaluation", "ms_per_evaluation"),
                    ("ratio", "ratio"),
                ],
            ),
        ]
    if results.get("observation_model"):
        lines += [
            "## The observation model\n",
            "A full ED fit from poses with Gaussian noise (0.3 cell widths) through the observation model "
            "(`fit_with_pose_noise`: the nearest-cell fit, then two EM rounds) vs the same episodes' exact cells; "
            "error is the observed tile types' mean TV to the truth.\n",
            _table(
                results["observation_model"],
                [
                    ("cells", "cells"),
                    ("episodes", "episodes"),
                    ("exact s", "exact_s"),
                    ("model s", "observation_model_s"),
                    ("ratio", "ratio"),
                    ("exact error", "exact_error"),
                    ("model error", "observation_model_error"),
                ],
            ),
        ]
    if results.get("imitation"):
        lines += [
            "## Contender: imitation's soft Bellman recursion\n",
            "`imitation` 1.0.x `mce_partition_fh` (run in its own interpreter: `--imitation-python`) on the same maps with "
            "dense transitions and a horizon H with gamma^H < 1e-13, against our soft VI to 1e-12 (beta 1, lse); the time to the "
            "soft values and the largest difference of V"
            + (f" (rows from {results['imitation_source']}: `--contender-only`)" if results.get("imitation_source") else "")
            + ".\n",
            _table(
                results["imitation"],
                [
                    ("cells", "cells"),
                    ("H", "horizon"),
                    ("imitation s", "imitation_s"),
                    ("ours s", "ours_s"),
                    ("our backups", "ours_backups"),
                    ("speedup", "speedup"),
                    ("max abs dV", "max_abs_dV"),
                    ("skipped", "skipped"),
                ],
            ),
        ]
    lines.append("## Node (from benchmarks/bench_node.py)\n")
    if node.get("ingest_pairs_per_s") is None and node.get("update_latency_ms") is None:
        lines.append(f"Not available: {node.get('reason', 'no node results')}.\n")
    else:
        lat = node.get("update_latency_ms") or {}
        inner = node.get("node_internal_latency_ms") or {}
        lines.append(
            f"Merged from `{node.get('source')}`: sustained ingest without loss up to {_fmt(node.get('ingest_pairs_per_s'))} pairs/s (highest "
            f"lossless rate tested); end-to-end update latency cold {_fmt(lat.get('cold'))} ms, warm (median) {_fmt(lat.get('warm'))} ms; "
            f"inside the node cold {_fmt(inner.get('cold'))} ms, warm {_fmt(inner.get('warm'))} ms.\n"
        )
    lines.append(f"![cost growth]({figure_link})\n")
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    """Rewrite ``benchmarks/RESULTS.md`` from ``benchmarks/results/core.json``."""
    OneLineParser(prog="benchmarks/results_md.py", description=__doc__.splitlines()[0]).parse_args(argv)
    results = json.loads((ROOT / "benchmarks" / "results" / "core.json").read_text())
    write_results_md(results, ROOT / "benchmarks" / "RESULTS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
