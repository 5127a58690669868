"""Side-by-side benchmark of the tabular core: soft VI, ED gradients, ED fits.

Measures, in one run on one machine:

1. memory bandwidth (a large numpy copy) and the memory-streaming bound of one soft
   Bellman backup (bytes touched / bandwidth);
2. soft value iteration to convergence vs map size (16^2 ... 256^2) for each backup,
   plain fixed-point iteration and the Newton solver, with time per backup and peak
   memory (tracemalloc);
3. one exact ED gradient (value + gradient, cold start) vs size for ``sparse_adjoint``
   (ours), ``dense_forward`` (Herman et al.'s soft-Q gradient iteration, one system per
   parameter) and ``unrolled`` (torch autograd through value iteration), with ratios and
   the agreement of the gradients; a naive method is skipped, with the reason recorded,
   where its predicted time or memory exceeds the budget;
4. full ED estimates to convergence vs size (100 episodes) and vs the number of
   episodes (10, 100, 1000), each in a fresh process so its peak RSS is its own;
   and at 512^2 (``--large``: also 1024^2, ``--huge``: 2048^2) with 100 episodes per 4096 cells;
5. one warm-started online ED update on 32^2 after appending 10 episodes, and warm
   updates after one new episode at 32^2 ... 256^2 (``--large``: 1024^2), and 5 tasks'
   soft VI in one solve vs one task at 64^2, and a full ED fit (Laplace) whose episodes
   draw their task from 5 reward maps vs one whose episodes share one, at 64^2, each fit
   in its own process, alternately (``--tasks-only``: just these rows);
6. a full ED fit through the observation model (pose noise 0.3 cell widths) vs the same
   episodes' exact cells at 32^2 and 64^2;
7. with ``--imitation-python PATH`` (an interpreter where ``imitation`` 1.0.x is installed,
   its own venv), the contender: imitation's ``mce_partition_fh`` on the same maps (dense
   transitions, horizon H with gamma^H < 1e-13) against our soft VI, time and max |dV|;
8. the node's figures, merged from ``benchmarks/results/node.json`` (bench_node.py);
9. with ``--device DEVICE`` (torch-cpu or cuda) only the device rows: soft VI, one ED value
   + gradient and a full ED fit (``uncertainty: none``) through the numpy path and the
   torch path on DEVICE side by side at 64^2 ... 512^2 (``--large``: 1024^2; ``--quick``:
   32^2, 64^2), each row naming the device that produced it (``device_rows.py``);
10. with ``--kernels`` only the numpy-vs-compiled rows (``kernel_rows.py``): one backup at 64^2
   and 256^2 against the streamed bound, the 5-task vs 1-task ED fit at 64^2, the 1024^2 fit
   with uncertainty (``--large``: and the 1024^2 warm update), each by both paths side by side.

Wall-clock and CPU seconds are both recorded: the machine is shared, and the load
average at the start is in ``machine``.  Targets are checked in ``benchmarks/RESULTS.md``.

Run (inside ``source scripts/env.sh``)::

    python benchmarks/bench_core.py           # full run, a few minutes
    python benchmarks/bench_core.py --quick   # sizes up to 32^2, every method, < 1 min
    python benchmarks/bench_core.py --large   # also the 1024^2 rows (minutes, several GB)
    python benchmarks/bench_core.py --tasks-only  # the several-task rows only (about a minute)
    python benchmarks/bench_core.py --device cuda  # numpy against the torch path on the GPU only
    python benchmarks/bench_core.py --kernels --large  # numpy against the compiled kernels only (minutes)

Writes ``benchmarks/results/core.json`` (``--quick``: ``core_quick.json``, ``--tasks-only``: ``core_tasks.json``,
``--device``: ``core_device.json``, ``--kernels``: ``core_kernels.json`` and ``kernels.md``),
``benchmarks/results/scaling.png`` and ``benchmarks/RESULTS.md`` (full run only);
``--out PATH`` writes the JSON to PATH and a full run's scaling.png and RESULTS.md beside it.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from irld_ros.commands.flags import OneLineParser, OutputPath  # noqa: E402
from irld_ros.core.config import EstimatorConfig  # noqa: E402
from irld_ros.core.demos import Transitions, simulate_demos  # noqa: E402
from irld_ros.core.dynamics import logits_from_probs, state_outcome_probs, true_dynamics  # noqa: E402
from irld_ros.core.estimators import IRLDProblem, SufficientStats  # noqa: E402
from irld_ros.core.gridworld import TileMap, successors  # noqa: E402
from irld_ros.core.maps.thesis import random_tile_map  # noqa: E402
from irld_ros.core.planning import BACKUPS, BellmanKernel, bellman_backup, soft_value, soft_value_iteration  # noqa: E402

BETA, GAMMA, LENGTH = 5.0, 0.9, 30
GRAD_TIME_BUDGET_S = 60.0
GRAD_MEMORY_BUDGET_MB = 8_000.0


# ------------------------------------------------------------------ problems


def make_map(n: int, seed: int = 0) -> TileMap:
    """A random clustered n x n land / pit map with n / 8 goals and n starts."""
    return random_tile_map(np.random.default_rng(seed), shape=(n, n), n_goals=max(2, n // 8), n_starts=max(8, n))


def make_demos(tile_map: TileMap, episodes: int, seed: int = 0) -> Transitions:
    """``episodes`` simulated episodes of LENGTH steps under the true dynamics."""
    sim = simulate_demos(
        tile_map, true_dynamics(tile_map), beta=BETA, gamma=GAMMA, n_demos=episodes, length=LENGTH, rng=np.random.default_rng(seed + 1)
    )
    return sim.transitions


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """``(result, wall seconds, CPU seconds)`` of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def peak_rss_mb() -> float:
    """Peak resident set size of this process image so far (VmHWM), MB.

    Read from /proc (``ru_maxrss`` survives exec, so a spawned child would report its
    parent's peak); ``ru_maxrss`` where /proc is missing.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def isolated(fn: Callable[..., dict], *args: Any) -> dict:
    """Run ``fn(*args)`` in a fresh (spawned) process; its peak RSS is its own."""
    ctx = mp.get_context("spawn")
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(fn, args)


# ------------------------------------------------------------------ 1. bandwidth


def bandwidth_gb_s(n_bytes: int = 256 * 2**20, repeats: int = 5) -> float:
    """Best-of ``repeats`` copy bandwidth, counting bytes read + written, GB/s."""
    a = np.ones(n_bytes // 8)
    b = np.empty_like(a)
    np.copyto(b, a)
    best = min(timed(lambda: np.copyto(b, a))[1] for _ in range(repeats))
    return 2 * a.nbytes / best / 1e9


def backup_bytes(S: int, A: int = 5, O: int = 5) -> dict[str, int]:
    """Bytes one soft Bellman backup must touch.

    ``model``: the per-state sparse model ``soft_value_iteration`` receives -- read
    P (S A O float64), succ (S O int64), R and V (S each), write Q (S A) and V (S).
    ``compulsory``: what any kernel must stream when P is shared per tile type (as in
    ours) -- succ, R, V read, V written; Q need not be stored by a fused kernel.
    ``streamed``: what our kernel must stream per backup -- six int32 indices per state
    (the successors and the CSR column of its row), V read, Q written: 72 B/state.
    """
    return {
        "model": S * (A * O * 8 + O * 8 + 8 + 8 + A * 8 + 8),
        "compulsory": S * (O * 8 + 8 + 8 + 8),
        "streamed": S * (6 * 4 + 8 + A * 8),
    }


# ------------------------------------------------------------------ 2. soft VI


def soft_vi_rows(n: int, repeats: int) -> list[dict]:
    """Soft VI to convergence on an n x n map for every backup and solver."""
    m = make_map(n)
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    succ, R = successors(m), m.reward_of_state
    rows = []
    for backup in BACKUPS:
        for solver in ("fixed_point", "newton"):

            def run(backup: str = backup, solver: str = solver) -> Any:
                return soft_value_iteration(R, P, succ, beta=BETA, gamma=GAMMA, backup=backup, solver=solver)

            best = min((timed(run) for _ in range(repeats)), key=lambda t: t[1])
            vi, wall, cpu = best
            tracemalloc.start()
            run()
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            rows.append(
                {
                    "cells": n * n,
                    "backup": backup,
                    "solver": solver,
                    "seconds": wall,
                    "cpu_seconds": cpu,
                    "backups": vi.iterations,
                    "newton_steps": vi.newton_steps,
                    "krylov_iterations": vi.krylov_iterations,
                    "seconds_per_backup": wall / max(vi.iterations, 1),
                    "converged": vi.converged,
                    "residual": vi.residual,
                    "peak_mb": peak / 2**20,
                }
            )
    return rows


def backup_kernel_row(n: int, bandwidth: float) -> dict:
    """Time of one backup (eq. 2.8 + 2.4) in our kernel vs the per-state numpy one, vs the bound."""
    m = make_map(n)
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    succ, R = successors(m), m.reward_of_state
    kernel = BellmanKernel.from_model(R, P, succ, GAMMA)
    V = np.random.default_rng(0).random(n * n)

    def ours() -> Any:
        return kernel.soft(kernel.q_values(V), BETA, "lse")

    def naive() -> Any:
        return soft_value(bellman_backup(V, R, P, succ, GAMMA), BETA, "lse")

    reps = max(20, 200_000 // (n * n))
    t_ours = min(timed(ours)[1] for _ in range(reps))
    t_naive = min(timed(naive)[1] for _ in range(max(5, reps // 4)))
    nbytes = backup_bytes(n * n)
    bound_model = nbytes["model"] / (bandwidth * 1e9)
    bound_comp = nbytes["compulsory"] / (bandwidth * 1e9)
    bound_streamed = nbytes["streamed"] / (bandwidth * 1e9)
    return {
        "cells": n * n,
        "backup": "lse",
        "kernel_us": t_ours * 1e6,
        "naive_numpy_us": t_naive * 1e6,
        "bytes_model": nbytes["model"],
        "bytes_compulsory": nbytes["compulsory"],
        "bound_model_us": bound_model * 1e6,
        "bound_compulsory_us": bound_comp * 1e6,
        "ratio_to_model_bound": t_ours / bound_model,
        "ratio_to_compulsory_bound": t_ours / bound_comp,
        "bytes_streamed": nbytes["streamed"],
        "bound_streamed_us": bound_streamed * 1e6,
        "ratio_to_streamed_bound": t_ours / bound_streamed,
    }


# ------------------------------------------------------------------ 3. ED gradient


def _gradient_problem(n: int, episodes: int = 100) -> tuple[IRLDProblem, SufficientStats, np.ndarray]:
    m = make_map(n)
    data = make_demos(m, episodes)
    problem = IRLDProblem.create(m, EstimatorConfig(pooling_strength=0.0))  # the references implement eq. 2.10 without pooling
    stats = SufficientStats.from_transitions(m, data)
    theta = logits_from_probs(problem.prior.mean) + np.random.default_rng(2).normal(scale=0.3, size=problem.prior.mean.shape)
    return problem, stats, theta


def gradient_child(n: int, method: str) -> dict:
    """One cold ED value + gradient on n x n by ``method`` (run in a fresh process)."""
    from reference_gradients import dense_forward_gradient, forward_lu_gradient

    from irld_ros.core.blas import single_threaded_blas
    from irld_ros.core.estimators.objective import EDObjective

    problem, stats, theta = _gradient_problem(n)
    base = peak_rss_mb()
    extra: dict[str, Any] = {}
    with single_threaded_blas():
        if method == "sparse_adjoint":

            def run() -> tuple[float, np.ndarray]:
                out = EDObjective(problem, stats)(theta)
                return out.value, out.grad_theta

            (value, grad), wall, cpu = min((timed(run) for _ in range(3)), key=lambda t: t[1])
        elif method == "dense_forward":
            (value, grad, its), wall, cpu = timed(lambda: dense_forward_gradient(problem, stats, theta))
            extra["gradient_iterations"] = its
        elif method == "dense_forward_lu":
            (value, grad), wall, cpu = timed(lambda: forward_lu_gradient(problem, stats, theta))
        else:
            import torch
            from reference_gradients import unrolled_gradient

            torch.set_num_threads(1)
            (value, grad, T), wall, cpu = timed(lambda: unrolled_gradient(problem, stats, theta))
            extra["unrolled_backups"] = T
        ref = EDObjective(problem, stats)(theta).grad_theta
        rel = float(np.max(np.abs(grad - ref)) / max(np.max(np.abs(ref)), 1e-300))
        if method == "unrolled":  # torch's allocations are not traced: RSS growth
            peak = peak_rss_mb() - base
        else:  # numpy's are: peak traced bytes of one more run
            tracemalloc.start()
            {
                "sparse_adjoint": lambda: EDObjective(problem, stats)(theta),
                "dense_forward": lambda: dense_forward_gradient(problem, stats, theta),
                "dense_forward_lu": lambda: forward_lu_gradient(problem, stats, theta),
            }[method]()
            peak = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
    return {
        "cells": n * n,
        "method": method,
        "seconds": wall,
        "cpu_seconds": cpu,
        "value": value,
        "rel_diff_to_sparse_adjoint": rel,
        "peak_mb": peak,
        **extra,
    }


def predicted_cost(n: int, method: str, measured: dict[str, list[dict]]) -> tuple[float, float]:
    """(seconds, MB) of a naive method at n x n, extrapolated from its smaller runs."""
    S = n * n
    P = 50
    T = 330
    if method == "dense_forward":
        mb = 5 * S * 5 * P * 8 / 2**20 + 4 * S * 5 * P * 8 / 2**20
    elif method == "unrolled":
        mb = T * S * 24 * 8 / 2**20
    else:
        mb = 10 * S * P * 8 / 2**20
    prev = measured.get(method, [])
    if prev:
        last = prev[-1]
        seconds = last["seconds"] * (S / last["cells"]) ** (1.5 if method == "dense_forward_lu" else 1.0)
    else:
        seconds = 0.0
    return seconds, mb


# ------------------------------------------------------------------ 4-5. ED fits


def fit_child(n: int, episodes: int) -> dict:
    """A full ED estimate (defaults: Laplace uncertainty) on n x n with ``episodes`` episodes."""
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.metrics import dynamics_error

    base = peak_rss_mb()
    m = make_map(n)
    data = make_demos(m, episodes)
    problem = IRLDProblem.create(m, EstimatorConfig())
    est, wall, cpu = timed(lambda: EDEstimator().fit(problem, data))
    stats = SufficientStats.from_transitions(m, data)
    err = dynamics_error(est.probs, true_dynamics(m), stats.observed)
    return {
        "cells": n * n,
        "episodes": episodes,
        "transitions": len(data),
        "seconds": wall,
        "cpu_seconds": cpu,
        "iterations": est.iterations,
        "evaluations": est.extra.get("evaluations"),
        "converged": est.converged,
        "peak_rss_mb": peak_rss_mb(),
        "peak_mb": peak_rss_mb() - base,
        "peak_mb_note": "RSS high-water growth over the process after imports (map, demos and fit)",
        "dynamics_error": err,
        "information_share": est.information_share.tolist(),
    }


def online_child(n: int, first: int, appended: int, rounds: int) -> dict:
    """Warm-started ED updates on n x n after appending ``appended`` episodes, ``rounds`` times."""
    from irld_ros.core.estimators.ed import EDEstimator

    m = make_map(n)
    problem = IRLDProblem.create(m, EstimatorConfig())
    data = make_demos(m, first)
    est = EDEstimator().fit(problem, data)
    updates = []
    for r in range(rounds):
        new = make_demos(m, appended, seed=100 + r)
        data = Transitions.concatenate([data, Transitions(new.s, new.a, new.s_next, new.episode + first + r * appended, new.weight)])
        est, wall, cpu = timed(lambda data=data, est=est: EDEstimator().fit(problem, data, warm_start=est))
        krylov = est.extra.get("krylov_iterations")
        updates.append(
            {"seconds": wall, "cpu_seconds": cpu, "iterations": est.iterations, "krylov_iterations": krylov, "transitions": len(data)}
        )
    return {
        "cells": n * n,
        "first_episodes": first,
        "appended_episodes": appended,
        "updates": updates,
        "seconds": float(np.median([u["seconds"] for u in updates])),
        "cpu_seconds": float(np.median([u["cpu_seconds"] for u in updates])),
        "peak_rss_mb": peak_rss_mb(),
    }


def task_rewards(tile_map: TileMap, n_tasks: int) -> np.ndarray:
    """``n_tasks`` reward maps of one map: its rewards rolled by 37 t cells (the goals move,
    the tile types stay); (n_tasks, S)."""
    return np.stack([np.roll(tile_map.reward_of_state, 37 * t) for t in range(n_tasks)])


def tasks_child(n: int, n_tasks: int) -> dict:
    """Soft VI of ``n_tasks`` reward maps on n x n in one solve vs one task (fresh process)."""
    from irld_ros.core.planning import soft_value_iteration_tasks

    m = make_map(n)
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    succ = successors(m)
    R = task_rewards(m, n_tasks)
    one = min(timed(lambda: soft_value_iteration(R[0], P, succ, beta=BETA, gamma=GAMMA))[1] for _ in range(3))
    joint = min(timed(lambda: soft_value_iteration_tasks(R, P, succ, beta=BETA, gamma=GAMMA))[1] for _ in range(3))
    return {"cells": n * n, "tasks": n_tasks, "one_task_s": one, "tasks_s": joint, "ratio": joint / one, "peak_rss_mb": peak_rss_mb()}


def task_fit_child(n: int, n_tasks: int, episodes: int, copies: bool = False) -> dict:
    """A full ED estimate (defaults: Laplace uncertainty) on n x n from ``episodes`` episodes,
    each drawing its task from the first ``n_tasks`` of :func:`task_rewards` (fresh process);
    ``copies``: from ``n_tasks`` copies of the first (the one-task episodes and, up to
    rounding, the one-task fit, solved on ``n_tasks`` times the states).

    The episodes come from one seed whatever ``n_tasks`` is (the tasks are drawn from their
    own stream, so the starts and the action and outcome draws are shared) and avoid the
    pits, so that every fit has the same unobserved tile type and the same starts.
    """
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.tasks import task_union_map

    m = make_map(n)
    R = np.repeat(task_rewards(m, 1), n_tasks, axis=0) if copies else task_rewards(m, n_tasks)
    sim = simulate_demos(
        m,
        true_dynamics(m),
        beta=BETA,
        gamma=GAMMA,
        n_demos=episodes,
        length=LENGTH,
        rng=np.random.default_rng(1),
        task_rewards=R,
        reject_tile_types=("pit",),
    )
    problem = IRLDProblem.create(task_union_map(m, R), EstimatorConfig())
    est, wall, cpu = timed(lambda: EDEstimator().fit(problem, sim.transitions))
    evaluations = int(est.extra["evaluations"])
    return {
        "fit": f"{n_tasks} copies of one task" if copies else "one task" if n_tasks == 1 else f"{n_tasks} tasks",
        "cells": n * n,
        "tasks": n_tasks,
        "episodes": episodes,
        "tasks_with_episodes": int(np.unique(sim.transitions.task).size),
        "transitions": len(sim.transitions),
        "seconds": wall,
        "cpu_seconds": cpu,
        "iterations": est.iterations,
        "evaluations": evaluations,
        "backups": int(est.extra["backups"]),
        "krylov_iterations": int(est.extra["krylov_iterations"]),
        "ms_per_evaluation": 1e3 * wall / max(evaluations, 1),
        "converged": est.converged,
        "peak_rss_mb": peak_rss_mb(),
    }


def task_fit_rows(n: int, n_tasks: int, episodes: int, repeats: int) -> list[dict]:
    """:func:`task_fit_child` for one task, ``n_tasks`` tasks and ``n_tasks`` copies of one
    task, in turn, ``repeats`` times each (every fit in its own process); per case the
    fastest fit, with its ratio to the fastest one-task fit (``ratio``, also per L-BFGS
    evaluation)."""
    cases = [(1, False), (n_tasks, False), (n_tasks, True)]
    runs: dict[tuple[int, bool], list[dict]] = {case: [] for case in cases}
    for _ in range(repeats):
        for T, copies in cases:
            runs[T, copies].append(isolated(task_fit_child, n, T, episodes, copies))
    rows = []
    for fits in runs.values():
        row = dict(min(fits, key=lambda r: r["seconds"]))
        row["repeats"] = len(fits)
        row["all_seconds"] = [r["seconds"] for r in fits]
        rows.append(row)
    one = rows[0]
    for row in rows:
        row["ratio"] = row["seconds"] / one["seconds"]
        row["cpu_ratio"] = row["cpu_seconds"] / one["cpu_seconds"]
        row["ratio_per_evaluation"] = row["ms_per_evaluation"] / one["ms_per_evaluation"]
    return rows


TASK_FIT_KEYS = [
    "fit",
    "cells",
    "seconds",
    "cpu_seconds",
    "evaluations",
    "krylov_iterations",
    "ms_per_evaluation",
    "ratio",
    "cpu_ratio",
    "ratio_per_evaluation",
]


def observation_child(n: int, episodes: int, noise: float) -> dict:
    """A full ED fit on n x n from exact cells vs from poses with Gaussian noise ``noise``
    (cell widths) through the observation model (``fit_with_pose_noise``), same episodes."""
    from irld_ros.core.estimators.ed import EDEstimator
    from irld_ros.core.geometry import GridGeometry
    from irld_ros.core.metrics import dynamics_error
    from irld_ros.core.observation import NoisyEpisode, fit_with_pose_noise

    m = make_map(n)
    data = make_demos(m, episodes)
    geometry, rng = GridGeometry(n, n), np.random.default_rng(7)
    noisy = []
    for e in np.unique(data.episode):
        rows = np.flatnonzero(data.episode == e)
        cells = np.divmod(np.append(data.s[rows], data.s_next[rows[-1]]), n)
        centres = np.stack([cells[1] + 0.5, n - 1 - cells[0] + 0.5], axis=1)
        noisy.append(NoisyEpisode(centres + rng.normal(0.0, noise, centres.shape), data.a[rows]))
    problem = IRLDProblem.create(m, EstimatorConfig())
    exact, exact_s, _ = timed(lambda: EDEstimator().fit(problem, data))
    model, model_s, model_cpu = timed(lambda: fit_with_pose_noise(EDEstimator(), problem, noisy, geometry=geometry, pose_noise_std=noise))
    observed = SufficientStats.from_transitions(m, data).observed
    return {
        "cells": n * n,
        "episodes": episodes,
        "pose_noise": noise,
        "exact_s": exact_s,
        "observation_model_s": model_s,
        "observation_model_cpu_s": model_cpu,
        "ratio": model_s / exact_s,
        "exact_error": dynamics_error(exact.probs, true_dynamics(m), observed)["observed"],
        "observation_model_error": dynamics_error(model.probs, true_dynamics(m), observed)["observed"],
        "peak_rss_mb": peak_rss_mb(),
    }


IMITATION_SCRIPT = """
import json, sys, time
from types import SimpleNamespace
import numpy as np
import imitation
from imitation.algorithms.mce_irl import mce_partition_fh
d = np.load(sys.argv[1])
T, R, H, gamma = d["T"], d["R"], int(d["H"]), float(d["gamma"])
env = SimpleNamespace(horizon=H, state_dim=T.shape[0], action_dim=T.shape[1], transition_matrix=T, reward_matrix=R)
best = float("inf")
for _ in range(int(sys.argv[3])):
    t0 = time.perf_counter()
    V, Q, pi = mce_partition_fh(env, discount=gamma)
    best = min(best, time.perf_counter() - t0)
np.save(sys.argv[2], V[0])
print(json.dumps({"seconds": best, "version": imitation.__version__}))
"""
"""Runs ``imitation``'s finite-horizon soft Bellman recursion (``mce_partition_fh``) in its own interpreter."""
IMITATION_DENSE_LIMIT_BYTES = 2 * 2**30
"""Largest dense transition tensor (S x A x S float64) handed to the contender."""


def imitation_row(n: int, python: str, *, gamma: float = GAMMA, repeats: int = 2) -> dict:
    """Soft values of one map by ``imitation`` 1.0.x (dense T, horizon H with gamma^H < 1e-13,
    beta 1) and by ours (soft VI to 1e-12, beta 1, lse) side by side: seconds to the values,
    per backup, and the largest difference of V."""
    import subprocess
    import tempfile

    m = make_map(n)
    S = m.n_states
    row: dict[str, Any] = {"cells": S, "contender": "imitation mce_partition_fh"}
    if S * 5 * S * 8 > IMITATION_DENSE_LIMIT_BYTES:
        return row | {
            "skipped": f"its dense transition tensor needs {S * 5 * S * 8 / 2**30:.1f} GiB (limit {IMITATION_DENSE_LIMIT_BYTES / 2**30:.0f})"
        }
    P = state_outcome_probs(true_dynamics(m), m.tile_of_state)
    succ = successors(m)
    H = int(np.ceil(np.log(1e-13) / np.log(gamma)))
    ours = None
    best = float("inf")
    for _ in range(repeats):
        ours, wall, _ = timed(lambda: soft_value_iteration(m.reward_of_state, P, succ, beta=1.0, gamma=gamma, backup="lse", tol=1e-12))
        best = min(best, wall)
    assert ours is not None
    T = np.zeros((S, 5, S))
    np.add.at(T, (np.arange(S)[:, None, None], np.arange(5)[None, :, None], succ[:, None, :]), P)
    with tempfile.TemporaryDirectory() as tmp:
        np.savez(Path(tmp) / "mdp.npz", T=T, R=m.reward_of_state, H=H, gamma=gamma)
        del T
        run = subprocess.run(
            [python, "-c", IMITATION_SCRIPT, str(Path(tmp) / "mdp.npz"), str(Path(tmp) / "V.npy"), str(repeats)],
            capture_output=True,
            text=True,
            timeout=3600,
            check=False,
        )
        if run.returncode != 0:
            return row | {
                "skipped": f"the contender failed: {run.stderr.strip().splitlines()[-1] if run.stderr.strip() else run.returncode}"
            }
        theirs = json.loads(run.stdout.strip().splitlines()[-1])
        V = np.load(Path(tmp) / "V.npy")
    return row | {
        "imitation_version": theirs["version"],
        "horizon": H,
        "imitation_s": theirs["seconds"],
        "imitation_per_backup_us": theirs["seconds"] / H * 1e6,
        "ours_s": best,
        "ours_backups": int(ours.iterations),
        "speedup": theirs["seconds"] / best,
        "max_abs_dV": float(np.max(np.abs(V - ours.V))),
    }


def imitation_block(results: dict[str, Any], python: str, *, quick: bool) -> None:
    """The contender rows (item 7), printed."""
    results["imitation"] = [imitation_row(n, python) for n in ([16] if quick else [16, 32, 64, 128])]
    print_table(
        "soft values: imitation's mce_partition_fh (its own interpreter) vs ours",
        results["imitation"],
        ["cells", "horizon", "imitation_s", "ours_s", "ours_backups", "speedup", "max_abs_dV", "skipped"],
    )


# ------------------------------------------------------------------ 8. node


def merge_contender(results: dict[str, Any]) -> None:
    """The contender rows of the last ``--contender-only`` run (benchmarks/results/core_contender.json),
    when this run has no ``--imitation-python``: the report names their file and start time."""
    path = ROOT / "benchmarks" / "results" / "core_contender.json"
    if not path.exists():
        return
    raw = json.loads(path.read_text())
    if raw.get("imitation"):
        results["imitation"] = raw["imitation"]
        results["imitation_source"] = f"{shown(path)}, run started {raw.get('machine', {}).get('started_utc', '?')} UTC"


def node_block() -> dict:
    """Summary of benchmarks/results/node.json (bench_node.py), or null with a reason."""
    path = ROOT / "benchmarks" / "results" / "node.json"
    if not path.exists():
        return {
            "ingest_pairs_per_s": None,
            "update_latency_ms": None,
            "reason": f"{shown(path)} does not exist: run benchmarks/bench_node.py",
        }
    raw = json.loads(path.read_text())
    lossless = [r for r in raw.get("ingest", []) if r.get("lost_pairs", 1) == 0]
    ingest = max((r["achieved_rate"] for r in lossless), default=None)
    cold = warm = cold_node = warm_node = None
    for block in raw.get("latency", []):
        if block.get("uncertainty") != "laplace" or block.get("variant", "default") != "default":
            continue
        eps = block.get("episodes", [])
        c = [e for e in eps if not e.get("warm")]
        w = [e for e in eps if e.get("warm")]
        if c:
            cold, cold_node = 1e3 * c[0]["latency_s"], 1e3 * c[0]["node_latency_s"]
        if w:
            warm = 1e3 * float(np.median([e["latency_s"] for e in w]))
            warm_node = 1e3 * float(np.median([e["node_latency_s"] for e in w]))
    return {
        "source": shown(path),
        "ingest_pairs_per_s": ingest,
        "ingest_note": "highest tested publish rate with no lost pairs",
        "update_latency_ms": {"cold": cold, "warm": warm},
        "node_internal_latency_ms": {"cold": cold_node, "warm": warm_node},
        "raw": raw,
    }


# ------------------------------------------------------------------ report


def machine_info() -> dict:
    """The machine, the software and the load at the start."""
    cpu, flags = "", set()
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = next(line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
        flags = set(next(line.split(":", 1)[1].split() for line in lines if line.startswith("flags")))
    except (OSError, StopIteration):
        pass
    import scipy

    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        # the widest SIMD numpy can use sets the speed of its exp / log loops (the soft backup)
        "simd": [f for f in ("avx512f", "avx2", "avx") if f in flags],
        "memory_gib": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "load_average_1_5_15": list(os.getloadavg()),
        "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
    }


def plot(results: dict, path: Path) -> None:
    """Log-log cost growth: soft VI, ED gradient and ED fit time vs cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    for backup in BACKUPS:
        for solver, style in (("fixed_point", "--"), ("newton", "-")):
            rows = [r for r in results["soft_vi"] if r["backup"] == backup and r["solver"] == solver]
            if rows:
                ax.loglog([r["cells"] for r in rows], [r["cpu_seconds"] for r in rows], style, marker="o", label=f"{backup} {solver}")
    ax.set(title="soft VI to convergence (tol 1e-10)", xlabel="cells", ylabel="CPU seconds")
    ax.legend(fontsize=7)
    ax = axes[1]
    for method in ("sparse_adjoint", "dense_forward", "dense_forward_lu", "unrolled"):
        rows = [r for r in results["ed_gradient"] if r["method"] == method and r.get("cpu_seconds") is not None]
        if rows:
            ax.loglog([r["cells"] for r in rows], [r["cpu_seconds"] for r in rows], marker="o", label=method)
    ax.set(title="one exact ED value + gradient (cold)", xlabel="cells", ylabel="CPU seconds")
    ax.legend(fontsize=7)
    ax = axes[2]
    rows = [r for r in results["ed_fit"] if r["episodes"] == 100]
    if rows:
        ax.loglog([r["cells"] for r in rows], [r["seconds"] for r in rows], marker="o", label="ED fit, 100 episodes (wall)")
        ax.loglog([r["cells"] for r in rows], [r["cpu_seconds"] for r in rows], marker="s", ls="--", label="ED fit, 100 episodes (CPU)")
    cells = sorted({r["cells"] for r in results["ed_fit"]})
    if cells:
        ref = rows[0]["seconds"] if rows else 1.0
        ax.loglog(cells, [ref * c / cells[0] for c in cells], ":", color="grey", label="linear in cells")
    ax.set(title="full ED estimate to convergence", xlabel="cells", ylabel="seconds")
    fig.suptitle("CPU seconds of the benchmark process (the machine is shared; wall-clock in core.json)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def print_table(title: str, rows: list[dict], keys: list[str]) -> None:
    """A plain-text table of ``keys`` of ``rows``."""
    print(f"\n== {title}")
    print("  ".join(f"{k:>14}" for k in keys))
    for r in rows:
        cells = []
        for k in keys:
            v = r.get(k)
            cells.append(f"{v:>14.4g}" if isinstance(v, float) else f"{v!s:>14}")
        print("  ".join(cells))


class ReportPaths(NamedTuple):
    """Where a run writes: the JSON, and after a full run the figure and RESULTS.md."""

    json: Path
    figure: Path
    results_md: Path


def report_paths(
    out: Path | None, *, quick: bool, tasks_only: bool = False, contender_only: bool = False, device: bool = False, kernels: bool = False
) -> ReportPaths:
    """The repository's report files by default; with ``--out``, scaling.png and RESULTS.md beside the JSON."""
    if out is None:
        results = ROOT / "benchmarks" / "results"
        flags = [
            (kernels, "core_kernels.json"),
            (device, "core_device.json"),
            (contender_only, "core_contender.json"),
            (tasks_only, "core_tasks.json"),
            (quick, "core_quick.json"),
        ]
        name = next((file for on, file in flags if on), "core.json")
        return ReportPaths(results / name, results / "scaling.png", ROOT / "benchmarks" / "RESULTS.md")
    return ReportPaths(out, out.parent / "scaling.png", out.parent / "RESULTS.md")


def shown(path: Path) -> str:
    """``path`` as printed: relative to the repository when inside it, else as given."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def build_parser() -> argparse.ArgumentParser:
    """The flags; a bad value is one sentence and exit code 2 before any work."""
    parser = OneLineParser(prog="benchmarks/bench_core.py", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="sizes up to 32^2, every method, under a minute")
    parser.add_argument("--large", action="store_true", help="also the 1024^2 fit and warm-update rows (several minutes, several GB)")
    parser.add_argument("--huge", action="store_true", help="with --large: also the 2048^2 fit row (about 6 minutes, 12 GB)")
    parser.add_argument(
        "--tasks-only", action="store_true", help="only the several-task rows (soft VI and full ED fits of 5 tasks vs one), printed"
    )
    parser.add_argument(
        "--imitation-python",
        default=None,
        help="a Python interpreter with imitation 1.0.x installed (its own venv, not the project's): adds the contender rows",
    )
    parser.add_argument("--contender-only", action="store_true", help="only the contender rows (needs --imitation-python), printed")
    parser.add_argument(
        "--kernels",
        action="store_true",
        help="only the numpy-vs-compiled rows (backup at 64^2 and 256^2, 5-task vs 1-task fit at 64^2, 1024^2 fit; "
        "--large: also the 1024^2 warm update), printed, with benchmarks/results/kernels.md",
    )
    parser.add_argument(
        "--device",
        choices=("torch-cpu", "cuda"),
        default=None,
        help="only the device rows: soft VI, an ED gradient and an ED fit, numpy against the torch path on this device (64^2 ... 512^2)",
    )
    parser.add_argument(
        "--out",
        type=OutputPath("JSON", is_file=True),
        default=None,
        help="JSON path; a full run writes scaling.png and RESULTS.md beside it "
        "(default: benchmarks/results/core.json, core_quick.json with --quick; the figure in benchmarks/results/, RESULTS.md in benchmarks/)",
    )
    return parser


def tasks_block(results: dict[str, Any], *, quick: bool) -> None:
    """The several-task rows (item 5's last two), printed."""
    n = 32 if quick else 64
    results["tasks"] = [isolated(tasks_child, n, 5)]
    print_table("5 tasks in one solve vs one task", results["tasks"], ["cells", "tasks", "one_task_s", "tasks_s", "ratio"])
    results["task_fit"] = task_fit_rows(n, 5, 100, 1 if quick else 2)
    print_table(
        f"full ED fit, episodes' tasks drawn from 5 reward maps vs one ({n}^2, 100 episodes, fastest of each)",
        results["task_fit"],
        TASK_FIT_KEYS,
    )


def kernels_block(results: dict[str, Any], *, quick: bool, large: bool) -> None:
    """The numpy-vs-compiled rows (item 10), printed."""
    import numba
    from kernel_rows import BACKUP_KEYS, FIT_KEYS, TASK_KEYS, UPDATE_KEYS, backup_rows, fit_rows, task_fit_rows, warm_update_rows

    from irld_ros.core.blas import single_threaded_blas
    from irld_ros.core.kernels import warm

    results["machine"]["numba"] = numba.__version__
    results["kernel_warm_s"] = warm()
    bw = bandwidth_gb_s(64 * 2**20 if quick else 256 * 2**20)
    results["machine"]["copy_bandwidth_gb_s"] = bw
    with single_threaded_blas():
        results["kernel_backup"] = backup_rows((32,) if quick else (64, 256), bw, make_map)
    print_table(
        f"one soft Bellman backup (lse): numpy vs compiled vs the streamed bound ({bw:.1f} GB/s)", results["kernel_backup"], BACKUP_KEYS
    )
    n = 32 if quick else 64
    results["kernel_task_fit"] = task_fit_rows(n, 100, isolated)
    print_table(f"full ED fit at {n}^2, 5 tasks vs one, numpy vs compiled", results["kernel_task_fit"], TASK_KEYS)
    n = 64 if quick else 1024
    results["kernel_fit"] = fit_rows(n, isolated)
    print_table(f"full ED fit with uncertainty at {n}^2, numpy vs compiled", results["kernel_fit"], FIT_KEYS)
    if large:
        results["kernel_warm_update"] = warm_update_rows(n, isolated)
        print_table(f"warm update after one new episode at {n}^2, numpy vs compiled", results["kernel_warm_update"], UPDATE_KEYS)


def device_block(results: dict[str, Any], device: str, *, quick: bool, large: bool) -> None:
    """The device rows (item 9), printed."""
    import torch
    from device_rows import KEYS, device_rows, warm_up

    results["machine"]["torch"] = torch.__version__
    results["machine"]["gpu"] = torch.cuda.get_device_name() if device == "cuda" else None
    warm_up(device, make_map)
    results["device"] = []
    for n in [32, 64] if quick else [64, 128, 256, 512, *([1024] if large else [])]:
        results["device"] += device_rows(n, device, make_map, make_demos, repeats=2 if n <= 128 else 1)
        print(f"[bench] device rows {n}x{n} done", flush=True)
    print_table(f"numpy (cpu) against the torch path on {device} ({results['device'][0]['device']})", results["device"], KEYS)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring."""
    parser = build_parser()
    args = parser.parse_args(argv)
    quick = args.quick
    sizes = [16, 32] if quick else [16, 32, 64, 128, 256]
    paths = report_paths(
        args.out,
        quick=quick,
        tasks_only=args.tasks_only,
        contender_only=args.contender_only,
        device=args.device is not None,
        kernels=args.kernels,
    )
    out = paths.json
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"cannot create the directory of {str(out)!r}: {exc.strerror}")
    t_start = time.perf_counter()
    results: dict[str, Any] = {"machine": machine_info(), "quick": quick}

    from irld_ros.core.blas import single_threaded_blas

    if args.contender_only and not args.imitation_python:
        parser.error("--contender-only needs --imitation-python PATH")
    if args.imitation_python and not (Path(args.imitation_python).is_file() and os.access(args.imitation_python, os.X_OK)):
        parser.error(f"--imitation-python {args.imitation_python!r} is not an executable file")
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            parser.error("--device cuda: torch sees no CUDA device on this machine; use --device torch-cpu")
    if args.tasks_only or args.contender_only or args.device or args.kernels:
        print(f"[bench] load average {results['machine']['load_average_1_5_15']}")
        if args.kernels:
            kernels_block(results, quick=quick, large=args.large)
        if args.device:
            device_block(results, args.device, quick=quick, large=args.large)
        if args.tasks_only:
            tasks_block(results, quick=quick)
        if args.imitation_python:
            imitation_block(results, args.imitation_python, quick=quick)
        results["machine"]["load_average_at_end"] = list(os.getloadavg())
        results["total_seconds"] = time.perf_counter() - t_start
        out.write_text(json.dumps(results, indent=1, default=float))
        if args.kernels and not quick:
            from kernel_rows import markdown

            (out.parent / "kernels.md").write_text(markdown(results))
        print(
            f"\n[bench] load average at the end {results['machine']['load_average_at_end']}; wrote {shown(out)} in {results['total_seconds']:.0f} s"
        )
        return 0
    bw = bandwidth_gb_s(64 * 2**20 if quick else 256 * 2**20)
    results["machine"]["copy_bandwidth_gb_s"] = bw
    print(f"[bench] copy bandwidth {bw:.1f} GB/s; load average {results['machine']['load_average_1_5_15']}")

    with single_threaded_blas():
        results["backup_kernel"] = [backup_kernel_row(n, bw) for n in sizes]
        print_table(
            "one soft Bellman backup (lse) vs the memory-streaming bound",
            results["backup_kernel"],
            ["cells", "kernel_us", "naive_numpy_us", "bound_model_us", "bound_compulsory_us", "ratio_to_model_bound"],
        )
        results["soft_vi"] = []
        for n in sizes:
            results["soft_vi"] += soft_vi_rows(n, repeats=2 if n <= 64 else 1)
            print(f"[bench] soft VI {n}x{n} done ({time.perf_counter() - t_start:.0f} s)", flush=True)
    print_table(
        "soft VI to convergence", results["soft_vi"], ["cells", "backup", "solver", "seconds", "backups", "seconds_per_backup", "peak_mb"]
    )

    grads: list[dict] = []
    by_method: dict[str, list[dict]] = {}
    for n in sizes:
        for method in ("sparse_adjoint", "dense_forward", "dense_forward_lu", "unrolled"):
            if method != "sparse_adjoint":
                sec, mb = predicted_cost(n, method, by_method)
                if sec > GRAD_TIME_BUDGET_S or mb > GRAD_MEMORY_BUDGET_MB:
                    grads.append(
                        {
                            "cells": n * n,
                            "method": method,
                            "seconds": None,
                            "skipped": f"predicted {sec:.0f} s and {mb:.0f} MB exceed the budget ({GRAD_TIME_BUDGET_S:.0f} s, {GRAD_MEMORY_BUDGET_MB:.0f} MB)",
                        }
                    )
                    continue
            row = isolated(gradient_child, n, method)
            grads.append(row)
            by_method.setdefault(method, []).append(row)
        print(f"[bench] ED gradient {n}x{n} done ({time.perf_counter() - t_start:.0f} s)", flush=True)
    for row in grads:
        ours = next((r for r in grads if r["cells"] == row["cells"] and r["method"] == "sparse_adjoint"), None)
        if row.get("seconds") is not None and ours is not None and row["method"] != "sparse_adjoint":
            row["ratio_to_sparse_adjoint"] = row["seconds"] / ours["seconds"]
            row["cpu_ratio_to_sparse_adjoint"] = row["cpu_seconds"] / ours["cpu_seconds"]
    results["ed_gradient"] = grads
    print_table(
        "one exact ED value + gradient",
        grads,
        ["cells", "method", "seconds", "cpu_seconds", "ratio_to_sparse_adjoint", "rel_diff_to_sparse_adjoint", "peak_mb"],
    )

    fits = []
    for n in sizes:
        fits.append(isolated(fit_child, n, 100))
        print(f"[bench] ED fit {n}x{n} done ({time.perf_counter() - t_start:.0f} s)", flush=True)
    for n in [] if quick else [512, *([1024] if args.large else []), *([2048] if args.large and args.huge else [])]:
        fits.append(isolated(fit_child, n, 100 * n * n // 4096))
        print(f"[bench] ED fit {n}x{n} ({100 * n * n // 4096} episodes) done ({time.perf_counter() - t_start:.0f} s)", flush=True)
    n_demo = 32 if quick else 64
    for episodes in (10, 1000) if not quick else (10,):
        fits.append(isolated(fit_child, n_demo, episodes))
    results["ed_fit"] = fits
    print_table(
        "full ED estimate to convergence",
        fits,
        ["cells", "episodes", "transitions", "seconds", "cpu_seconds", "iterations", "evaluations", "peak_mb"],
    )

    results["online_update"] = isolated(online_child, 32, 100, 10, 3 if quick else 5)
    print_table(
        "online update (32^2, warm start after appending 10 episodes)",
        results["online_update"]["updates"],
        ["transitions", "seconds", "cpu_seconds", "iterations"],
    )

    results["online_scale"] = []
    for n in [32] if quick else [32, 128, 256, *([1024] if args.large else [])]:
        row = isolated(online_child, n, max(1, 100 * n * n // 4096), 1, 3 if quick else 5)
        results["online_scale"].append(row)
        print(f"[bench] warm update {n}x{n} (one new episode) median {row['seconds'] * 1e3:.0f} ms", flush=True)
    tasks_block(results, quick=quick)

    results["observation_model"] = [
        isolated(observation_child, n, max(10, 100 * n * n // 4096), 0.3) for n in ([16] if quick else [32, 64])
    ]
    print_table(
        "observation model (pose noise 0.3 cell widths) vs exact cells, full ED fit",
        results["observation_model"],
        ["cells", "episodes", "exact_s", "observation_model_s", "ratio", "exact_error", "observation_model_error"],
    )

    if args.imitation_python:
        imitation_block(results, args.imitation_python, quick=quick)
    elif not quick:
        merge_contender(results)
    results["node"] = node_block()
    results["total_seconds"] = time.perf_counter() - t_start
    out.write_text(json.dumps(results, indent=1, default=float))
    print(f"\n[bench] wrote {shown(out)} in {results['total_seconds']:.0f} s")
    if not quick:
        plot(results, paths.figure)
        from results_md import write_results_md

        write_results_md(
            results,
            paths.results_md,
            json_name=shown(out),
            figure_name=shown(paths.figure),
            figure_link=os.path.relpath(paths.figure.resolve(), paths.results_md.parent.resolve()),
        )
        print(f"[bench] wrote {shown(paths.figure)} and {shown(paths.results_md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
