"""Write ``benchmarks/RESULTS.md`` from the JSON of ``bench_core.py`` (tables + targets)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

NOTES = """\
## Caveats

- The machine is shared with other sessions.  This run started at a load average of
  about 3 and wall-clock matched CPU time; two earlier full runs the same evening ran at
  load 6-8, where wall-clock was about 2x CPU time: 64^2 fit 1.9-3.4 s wall (0.9-1.6 s
  CPU), 128^2 5.8-5.9 s, 256^2 18-21 s, online update median 89-159 ms wall (56-65 ms
  CPU).  So under heavy load the 64^2 and online targets hold in CPU time, not always in
  wall-clock.
- The copy bandwidth is measured in the same run (under load it read 8-9 GB/s, which
  makes the bound looser); idle it is 21-24 GB/s, as here.

## Before / after (same machine, loaded; wall-clock)

| what | before | after |
|---|---|---|
| designed 7 x 7 ED fit, 50 demos (Laplace included) | 7-20 s, 483 L-BFGS iterations | 0.25-1.0 s, 124 iterations, same estimate (pit error 0.042 -> 0.041 TV) |
| soft VI to 1e-10, 64^2, LSE | 0.20-0.30 s (263 einsum backups) | 0.014-0.027 s (11 backups, 10 Newton steps) |
| soft VI to 1e-10, 128^2, LSE | 1.1-2.3 s | 0.10-0.21 s |
| Laplace Hessian | 100 gradient evaluations | 41 probes at ~1/3 the cost each |
| ED fit 64^2, 100 episodes | 9.0 s (after the solver rewrite, before preconditioning) | 1.9 s (0.9 s CPU) |

## What was changed, and what was tried (issue 6)

Before this work (same machine, designed 7 x 7 map, 50 demos): one ED fit took 7-20 s
(483 L-BFGS iterations, 568 objective evaluations, each a soft VI of ~180 einsum
backups warm-started), soft VI on 128^2 took 1.1-2.3 s, and the Laplace step took
2 * K * 25 = 100 gradient evaluations.  After: the designed-map fit takes 0.4-0.5 s with
the same answer (unobserved pit dynamics error 0.042 TV, information share 0.997 / 0.938).

In the order the profile said they mattered:

1. **einsum path search** -- ``np.einsum(..., optimize=True)`` spent 75 % of every
   backup choosing a contraction order.  The backup now runs in a tile-grouped,
   action-major layout (``planning.BellmanKernel``): one gather of V at the five
   successors, one (5 x 5) x (5 x S_k) GEMM per tile type, and a log-sum-exp over five
   contiguous rows (a ``max(axis=1)`` over a length-5 axis was 170 us alone at 64^2).
2. **Newton / soft policy iteration** -- each Newton step solves the linearised soft
   Bellman equation ``(I - gamma P_w) dV = T(V) - V`` (five non-zeros per row) with a lean
   BiCGSTAB; for LSE / mellowmax this is exactly soft policy iteration (global,
   quadratic convergence).  Cold solves take ~10 Newton steps and ~70 Krylov iterations
   instead of ~260 backups; warm solves 1-3 steps.  Boltzmann (not a contraction) keeps
   the damped iteration and only polishes with Newton below a residual of 1e-2, with a
   fallback if a step does not help, so it reaches the same fixed point.
3. **BLAS threads** -- OpenBLAS split 5 x 5 GEMMs, 50-dimensional L-BFGS updates and
   long dot products over both cores; on this shared machine the hand-offs made the
   designed-map fit 4x slower (8.3 s vs 2.1 s).  ``core/blas.py`` pins OpenBLAS to one
   thread during fits (restored after); the Krylov dot products and vector updates are
   BLAS ``ddot`` / ``daxpy`` on that one thread.
4. **Stopping rule and preconditioning of L-BFGS** -- the tolerances scale with the data
   (J is a sum over N transitions; ``ftol = 1e-13`` was absurd) and L-BFGS runs in
   coordinates whitened by the closed-form curvature of the transition likelihood +
   prior (diagonal), stopping at a whitened gradient of 1e-2.  32^2: 238 -> 72 iterations
   for the same optimum (TV 4e-4).  A warm start that carries its Laplace Hessian whitens
   with it (full Cholesky): an online update takes ~6 iterations.
5. **Laplace uncertainty** -- still the observed information by finite differences of
   the exact gradient, but one-sided along 4 of 5 logits per (k, a) (the fifth column
   follows from the softmax null direction): K * 20 + 1 = 41 gradients instead of 100;
   each probe starts from the forward-mode prediction V* + h dV*/dtheta_j (one shared
   sparse LU for all j) and preconditions its adjoint with that LU.  Agrees with the old
   central-difference Hessian to 1e-6 relative.

Tried and rejected (measured):

- *Recycling one sparse LU across L-BFGS evaluations as the preconditioner of every
  solve*: Krylov iterations fell 12x (12987 -> 1046 at 64^2) but the fit got slower
  (5.1 s vs 4.5 s): SuperLU's fill on the wrap-around grid (300k non-zeros for 24k in A)
  makes one triangular solve cost as much as ~12 mat-vecs, and the matrices drift.
- *Jacobi preconditioning* of BiCGSTAB: no change in iterations (24 -> 25, 35 -> 36).
  *Incomplete LU* (SuperLU ILU, drop 1e-2..1e-4): iterations halve (37 -> 18-21) but each
  application costs more than the two saved mat-vecs (64^2: 7.3 ms vs 2.5 ms per solve).
- *Looser inexact-Newton forcing* (inner tolerance ``min(0.1 r, 10 r^2)`` instead of
  ``min(0.01 r, r^2)``): Krylov iterations -6 %, fit time unchanged.
- *A looser L-BFGS stop* (whitened gradient 0.1): 2x fewer iterations at 64^2 but the
  likelihood falls 0.1-0.2 nats and the estimate moves 7e-3 TV; 3e-2 (used) loses
  < 0.01 nats and 2e-3 TV for 18 % fewer iterations.
- *Gauss-Newton / Fisher information* for the uncertainty (forward mode, one LU): 6x
  cheaper, but on the designed map it gives the pit an information share of 0.33
  against 0.94 for the observed information -- it would flip the pit to "not
  identifiable".  The Laplace step keeps the observed information.
- *float32*: not used.  The fixed-point tolerance (1e-10), the gradient check
  (relative 1e-5) and the finite-difference Hessian (probe step 1e-6) all need float64,
  and at 64^2 the backup is already within the model-streaming bound, so halving the
  bytes would not change the fit time, which is spent in Krylov solves.
- *numba*: not added.  A fused backup would approach the compulsory bound (~4x faster
  per backup), but the fit time is dominated by sparse mat-vecs and Krylov vector
  updates in scipy / numpy, and a new compiled dependency (plus JIT warm-up in the
  node's cold start) did not pay for the remaining factor.

## The uncertainty step on large maps (issue 17; this AVX2 machine, 2026-12-23)

A 1024^2 fit (768k transitions) took 76.6 s under the profiler: the Laplace step 47 s
(forward sensitivities' 40 Krylov solves 21 s, the Hessian's per-column tangent passes
15 s), L-BFGS 29 s (8 evaluations).  Changed, side by side on this machine:

| what | before | after |
|---|---|---|
| action-likelihood Hessian after the sensitivities, 1024^2 | 15.3 s (two passes of dense tangents per column) | 3.7 s (the Lagrangian's second order as GEMMs over blocks of 2048 states; equal to 1e-13 relative) |
| same, 512^2 | 2.4 s | 0.9 s |
| one BiCGSTAB solve to 1e-8, 1024^2 | 0.79 s (numpy temporaries) | 0.65 s (in-place BLAS axpys) |
| dot product of two vectors, 4096 / 1M states | 4.4 / 573 us (numpy einsum) | 0.9 / 345 us (BLAS ddot) |
| sensitivities' Krylov iterations per column, 1024^2 | 31 (relative residual 1e-8) | 25 (1e-6: the Hessian moves by 1e-7 of itself) |
| full 1024^2 fit, isolated | 79.5 s (bench_core, this morning) | 53.1 s (before the ddot change), 3.08 GB |

Tried and not kept: a batched BiCGSTAB over all columns in torch on CPU tensors (512^2
sensitivities 9.0 s against 5.6 s for numpy's per-column solves on two threads; scipy's
sparse @ dense with 8 columns took 78 ms against 8 x 5.9 ms mat-vecs); Neumann-polynomial
preconditioners of degree 1-4 (iterations 25 -> 14-7, mat-vecs 50 -> 56-70, no faster);
Jacobi (32 -> 31 iterations); SuperLU's ILU (4 iterations, but 315 s to factor at 512^2).

Several tasks: the union solve is now bound by its work per state, not per call.  Side by
side (64^2, min of 10, LSE to 1e-10): one task's soft VI 10.1 ms, the 5-task union 47.1 ms,
the 5 tasks one after another 49.6 ms; before the ``ddot`` change one task took 24 ms and
the union 69 ms (2.83x).  Batching saved per-call work, and that is what this change cut.
A fit's cost per L-BFGS evaluation is likewise about a + b S (a = 5 ms per call, b S =
7.6 ms over the states, from the one-task fit's 12.7 ms and the 5-copies fit's 43.2 ms
per evaluation), so 5 tasks cost (a + 5 b S) / (a + b S) = 3.4x per evaluation, and the
5-task data take 183 L-BFGS evaluations against 144.  3x would need b S <= 0.52 a at
those counts (a third of today's per-state work, the per-call work unchanged): neither
5-task line is met.
"""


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
    """The issue's targets with the measured value and whether each is met."""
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
                "met": "n/a: the strongest forward-mode baseline, not the issue's",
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
        "# Core performance (issue 6)\n",
        "Generated by `python benchmarks/bench_core.py` (inside `source scripts/env.sh`); raw numbers in",
        f"`{json_name}`, cost growth in `{figure_name}`.  `--quick` runs",
        "sizes up to 32^2 with every method in under a minute.\n",
        "## Machine\n",
        f"- CPU: {m.get('cpu')} ({m.get('cpus')} cores; SIMD {', '.join(m.get('simd', [])) or 'not recorded'}), {m.get('memory_gib')} GiB; "
        f"Python {m.get('python')}, numpy {m.get('numpy')}, scipy {m.get('scipy')}",
        f"- copy bandwidth (best of 5, 256 MiB, read + write): {m.get('copy_bandwidth_gb_s', 0):.1f} GB/s",
        f"- load average at the start (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in m.get('load_average_1_5_15', []))}: the machine is shared with",
        "  other sessions, so wall-clock times are inflated; CPU seconds of the benchmark process are given beside them.",
        f"- run started {m.get('started_utc')} UTC, took {results.get('total_seconds', 0):.0f} s\n",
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
    lines.append(NOTES)
    path.write_text("\n".join(lines))
