"""The compiled kernels (irld_ros.core.kernels) against the numpy reference of planning / implicit.

Seeded random maps of several sizes (below and above the dense-solve limit), every backup,
several tasks in one union kernel: each pass agrees to 1e-12 relative (elementwise, with an
absolute floor of 1e-12 of the array's largest magnitude for entries near zero), and so do
the fixed points, the adjoint and the forward sensitivities when their solves are tight.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.dynamics import slip_table, stuck_table
from irld_ros.core.errors import ParameterError
from irld_ros.core.implicit import adjoint_in_layout, forward_value_sensitivities
from irld_ros.core.planning import (
    BACKUPS,
    BellmanKernel,
    StateLayout,
    compiled_kernels,
    soft_value_iteration_tasks,
    solve_kernel,
    task_union_kernel,
    use_kernels,
)

pytest.importorskip("numba")

RTOL = 1e-12
SIZES = (7, 16, 40)  # 49 states (dense solves), 256 and 1600 (Krylov solves)


def assert_close(x: np.ndarray, ref: np.ndarray) -> None:
    """Elementwise ``|x - ref| <= RTOL (|ref| + max |ref|)``."""
    x, ref = np.asarray(x), np.asarray(ref)
    assert x.shape == ref.shape
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    err = np.abs(x - ref) / (np.abs(ref) + scale + 1e-300)
    assert float(np.max(err, initial=0.0)) <= RTOL, float(np.max(err))


def grid_model(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An n x n grid without wrap (moves off the grid stay), three tile types, random rewards:
    ``(group (S,), succ (S, 5), tables (3, 5, 5), R (S,))``."""
    rng = np.random.default_rng(seed)
    S = n * n
    r, c = np.divmod(np.arange(S), n)
    moves = [(-1, 0), (0, 1), (1, 0), (0, -1), (0, 0)]
    succ = np.stack([np.clip(r + dr, 0, n - 1) * n + np.clip(c + dc, 0, n - 1) for dr, dc in moves], axis=1)
    group = rng.choice(3, size=S, p=[0.6, 0.25, 0.15])
    random_table = rng.dirichlet(np.ones(5), size=5)
    return group, succ, np.stack([slip_table(0.2), random_table, stuck_table()]), rng.normal(size=S) * 3.0


def kernels_pair(n: int, seed: int = 0) -> tuple[BellmanKernel, BellmanKernel]:
    group, succ, tables, R = grid_model(n, seed)
    layout = StateLayout.from_groups(group, succ, 3)
    return BellmanKernel(layout, tables, R, 0.9, kernels="numpy"), BellmanKernel(layout, tables, R, 0.9, kernels="numba")


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("backup", BACKUPS)
def test_one_backup_and_the_soft_max_agree_with_numpy(n, backup):
    ref, jit = kernels_pair(n, seed=n)
    rng = np.random.default_rng(n)
    V = rng.normal(size=n * n) * 5.0
    Q = ref.q_values(V)
    assert_close(jit.q_values(V), Q)
    V_ref, pi_ref = ref.soft(Q, 5.0, backup)
    V_jit, pi_jit = jit.soft(Q, 5.0, backup)
    assert_close(V_jit, V_ref)
    assert_close(pi_jit, pi_ref)
    Q_f, V_f, pi_f = jit.soft_backup(V, None, 5.0, backup)
    assert_close(Q_f, Q)
    assert_close(V_f, V_ref)
    assert_close(pi_f, pi_ref)
    R2 = rng.normal(size=n * n)
    assert_close(jit.soft_backup(V, R2, 5.0, backup)[1], ref.soft(ref.q_values(V, R2), 5.0, backup)[0])


def test_the_soft_max_keeps_far_below_the_maximum_and_large_beta():
    ref, jit = kernels_pair(16)
    Q = np.random.default_rng(3).normal(size=(5, 256)) * 400.0  # beta (Q - max Q) down to about -1e4: exp underflows
    for beta in (0.01, 5.0, 50.0):
        for backup in BACKUPS:
            V_ref, pi_ref = ref.soft(Q, beta, backup)
            V_jit, pi_jit = jit.soft(Q, beta, backup)
            assert_close(V_jit, V_ref)
            assert_close(pi_jit, pi_ref)


def test_a_non_finite_value_propagates_along_every_outcome_that_can_happen():
    """Numpy multiplies by zero probabilities too (0 * nan = nan); the kernels skip them, so a NaN
    reaches the states whose successor it is under a possible outcome, a subset of numpy's."""
    ref, jit = kernels_pair(16)
    V = np.random.default_rng(4).normal(size=256)
    V[17] = np.nan
    _, V_ref, _ = ref.soft_backup(V, None, 5.0, "lse")
    _, V_jit, _ = jit.soft_backup(V, None, 5.0, "lse")
    group = np.searchsorted(ref.layout.bounds, np.arange(256), side="right") - 1
    possible = ref.tables[group].sum(axis=1).T > 0  # (O, S): outcome o has a positive probability at i
    reaches = np.any((ref.layout.succ_t == 17) & possible, axis=0)
    assert np.array_equal(~np.isfinite(V_jit), reaches)
    assert np.all(~np.isfinite(V_ref[reaches]))


@pytest.mark.parametrize("n", SIZES)
def test_system_data_and_the_adjoint_right_hand_side_agree(n):
    ref, jit = kernels_pair(n, seed=n + 1)
    w = np.random.default_rng(n).normal(size=(5, n * n))
    assert_close(jit.weighted_outcomes(w), ref.weighted_outcomes(w))
    assert_close(jit.system_data(w), ref.system_data(w))
    assert_close(jit.scatter_outcomes(w), ref.scatter_outcomes(w))


@pytest.mark.parametrize("n", SIZES)
def test_the_ell_coefficients_built_from_the_weights_are_the_gathered_csr_data(n):
    _, jit = kernels_pair(n, seed=n + 4)
    w = np.random.default_rng(n).dirichlet(np.ones(5), size=n * n).T.copy()
    entry, column = jit.layout.ell
    assert np.array_equal(entry, np.arange(entry.size).reshape(entry.shape[::-1]).T)  # every row: diagonal, five successors
    gathered = jit.jit.take(np.append(jit.system_data(w), 0.0), entry)
    built = jit.jit.system_ell(w, jit.layout.bounds, jit.tables, jit.gamma)
    assert np.array_equal(built, gathered)
    x = np.random.default_rng(n + 1).normal(size=n * n)
    y = np.empty(n * n)
    jit.jit.ell_matvec(built, column, x, y)
    rows = np.broadcast_to(np.arange(n * n), column.shape)
    A = sp.csr_matrix((built.reshape(-1), (rows.reshape(-1), column.reshape(-1))), shape=(n * n, n * n))
    assert_close(y, A @ x)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("transpose", [False, True])
def test_the_compiled_krylov_solve_agrees_with_numpy(n, transpose):
    ref, jit = kernels_pair(n, seed=n + 2)
    rng = np.random.default_rng(n)
    w = rng.dirichlet(np.ones(5), size=n * n).T
    b = rng.normal(size=n * n)
    atol = 1e-14 * float(np.linalg.norm(b))
    x_ref, _ = ref.solve_system(w, b, transpose=transpose, x0=None, atol=atol)
    x_jit, _ = jit.solve_system(w, b, transpose=transpose, x0=None, atol=atol)
    assert_close(x_jit, x_ref)
    A = ref.system_matrix_transpose(w) if transpose else ref.system_matrix(w)
    assert float(np.linalg.norm(A @ x_jit - b)) <= 10 * atol


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("backup", BACKUPS)
def test_fixed_points_and_the_adjoint_agree_with_numpy(n, backup):
    ref, jit = kernels_pair(n, seed=n + 3)
    options = {"beta": 2.0, "backup": backup, "tol": 1e-11, "max_iter": 5_000}
    sol_ref = solve_kernel(ref, **options)
    sol_jit = solve_kernel(jit, **options)
    assert sol_ref.converged and sol_jit.converged
    for x, y in ((sol_jit.Q, sol_ref.Q), (sol_jit.V, sol_ref.V), (sol_jit.pi, sol_ref.pi)):
        assert_close(x, y)
    g_Q = np.random.default_rng(n).normal(size=sol_ref.Q.shape)
    args = {"beta": 2.0, "backup": backup, "rtol": 1e-14}
    adj_ref = adjoint_in_layout(ref, Q=sol_ref.Q, V=sol_ref.V, pi=sol_ref.pi, g_Q=g_Q, **args)
    adj_jit = adjoint_in_layout(jit, Q=sol_ref.Q, V=sol_ref.V, pi=sol_ref.pi, g_Q=g_Q, **args)
    for x, y in ((adj_jit.grad_p, adj_ref.grad_p), (adj_jit.grad_R, adj_ref.grad_R), (adj_jit.nu, adj_ref.nu)):
        assert_close(x, y)


def test_the_krylov_sensitivities_agree_with_numpy():
    ref, jit = kernels_pair(40, seed=9)
    sol = solve_kernel(ref, beta=5.0, backup="lse", tol=1e-13, max_iter=1000)
    args = {"Q": sol.Q, "V": sol.V, "pi": sol.pi, "beta": 5.0, "backup": "lse", "method": "krylov"}
    fwd_ref = forward_value_sensitivities(ref, **args)
    fwd_jit = forward_value_sensitivities(jit, **args)
    # each column is solved to KRYLOV_RTOL (1e-6), so the two agree to that, not to 1e-12
    scale = float(np.max(np.abs(fwd_ref.dV)))
    assert float(np.max(np.abs(fwd_jit.dV - fwd_ref.dV))) <= 1e-5 * scale


@pytest.mark.parametrize("backup", BACKUPS)
def test_several_tasks_in_one_union_pass_agree_with_numpy(backup):
    group, succ, tables, _ = grid_model(16, seed=5)
    P = tables[group]
    R = np.random.default_rng(5).normal(size=(4, 256)) * 3.0
    union_ref = task_union_kernel(R, P, succ, 0.9, kernels="numpy")
    union_jit = task_union_kernel(R, P, succ, 0.9, kernels="numba")
    V = np.random.default_rng(6).normal(size=4 * 256)
    for x, y in zip(union_jit.soft_backup(V, None, 5.0, backup), union_ref.soft_backup(V, None, 5.0, backup)):
        assert_close(x, y)
    # |Q| reaches 83 here, so the residual floor is about 2e-14 (rounding): a bound of 1e-12 is
    # reachable and still far inside the RTOL * max |Q| (8e-11) the two must agree to
    options = {"beta": 5.0, "gamma": 0.9, "backup": backup, "tol": 1e-12}
    for a, b in zip(
        soft_value_iteration_tasks(R, P, succ, kernels="numba", **options),
        soft_value_iteration_tasks(R, P, succ, kernels="numpy", **options),
    ):
        assert a.converged and b.converged
        assert_close(a.Q, b.Q)
        assert_close(a.V, b.V)


def test_the_setting_selects_the_path_and_names_a_bad_value():
    assert EstimatorConfig().kernels == "auto"
    assert EstimatorConfig(kernels="numpy").validate().kernels == "numpy"
    with pytest.raises(ParameterError, match="kernels must be one of auto, numpy, numba, got 'cuda'"):
        EstimatorConfig(kernels="cuda").validate()
    with pytest.raises(ParameterError, match="kernels must be one of auto, numpy, numba, got 'fast'"):
        compiled_kernels("fast")
    ref, jit = kernels_pair(7)
    assert (ref.kernels, ref.jit, jit.kernels) == ("numpy", None, "numba")
    group, succ, tables, R = grid_model(7, 0)
    layout = StateLayout.from_groups(group, succ, 3)
    with use_kernels("numpy"):
        assert BellmanKernel(layout, tables, R, 0.9).kernels == "numpy"
    assert BellmanKernel(layout, tables, R, 0.9).kernels == "numba"  # auto, numba installed


def test_the_estimator_setting_reaches_every_kernel_of_a_fit(monkeypatch):
    """ED with kernels numpy and numba: every BellmanKernel a fit builds runs where the setting
    says, whatever the process default (here the other one); J and its gradient agree to 1e-10
    relative at any theta.  The two fits' optima agree only to the optimiser's tolerance
    (GTOL_WHITENED: a few hundredths of a std), as two runs of L-BFGS on J perturbed by rounding do."""
    from irld_ros.core.demos import simulate_demos
    from irld_ros.core.dynamics import true_dynamics
    from irld_ros.core.estimators import IRLDProblem
    from irld_ros.core.estimators.ed import EDEstimator, make_objective
    from irld_ros.core.estimators.latent import sufficient_stats
    from irld_ros.core.maps.thesis import random_tile_map

    m = random_tile_map(np.random.default_rng(3), shape=(12, 12), n_goals=2, n_starts=16, wrap=True)
    data = simulate_demos(m, true_dynamics(m), beta=5.0, gamma=0.9, n_demos=20, length=20, rng=np.random.default_rng(4)).transitions
    built: list[str] = []
    init = BellmanKernel.__init__

    def recording_init(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        init(self, *args, **kwargs)
        built.append(self.kernels)

    monkeypatch.setattr(BellmanKernel, "__init__", recording_init)
    fits = {}
    for kernels, other in (("numpy", "numba"), ("numba", "numpy")):
        built.clear()
        with use_kernels(other):
            # gamma held: with it free too this 20-episode fit's pit rests on a direction of J flat to
            # 1e-3 whose curvature's sign at the stopping point decides the pit's std (0.097 or 0.126
            # at L-BFGS stopping points 0.2 % apart in beta), so the two flags could differ
            fits[kernels] = EDEstimator().fit(IRLDProblem.create(m, EstimatorConfig(kernels=kernels, estimate_gamma=False)), data)
        assert built and set(built) == {kernels}, (kernels, sorted(set(built)), len(built))
        assert fits[kernels].converged
    assert np.array_equal(fits["numba"].identifiable, fits["numpy"].identifiable)
    assert abs(fits["numba"].log_likelihood["total"] - fits["numpy"].log_likelihood["total"]) <= 1e-2
    stats = sufficient_stats(m, data)
    objectives = {k: make_objective(IRLDProblem.create(m, EstimatorConfig(kernels=k)), stats) for k in ("numpy", "numba")}
    for theta in (fits["numpy"].theta, np.random.default_rng(0).normal(size=fits["numpy"].theta.shape)):
        ref, jit = objectives["numpy"](theta), objectives["numba"](theta)
        assert abs(jit.value - ref.value) <= 1e-10 * abs(ref.value)
        assert float(np.max(np.abs(jit.grad_theta - ref.grad_theta))) <= 1e-10 * float(np.max(np.abs(ref.grad_theta)))


def test_preloading_starts_one_thread_per_process_that_loads_the_kernels():
    from irld_ros.core import kernels, planning

    planning.preload_kernels()
    planning.preload_kernels()
    assert len(planning._preloading) == 1
    planning._preloading[0].join(timeout=300)
    assert not planning._preloading[0].is_alive()
    assert kernels.chain_posteriors.signatures and kernels.bicgstab.signatures  # warm() ran them
