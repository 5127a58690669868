"""Exact gradients through the soft Bellman fixed point by implicit differentiation.

At the fixed point Q* = F(Q*, theta, R) of eq. 2.8, for any objective J(Q*, theta),

    dJ/dtheta = dJ/dtheta|_direct + lambda^T dF/dtheta,   (I - dF/dQ)^T lambda = dJ/dQ.

This is the adjoint of Herman et al.'s soft-Q gradient iteration (eq. 2.12-2.14): one
linear solve per gradient instead of one system per parameter.  With
``w[s, a] = dV(s)/dQ(s, a)`` (the policy for the LSE and mellowmax backups), the adjoint
reduces to a system over states only:

    lambda[s, a] = g[s, a] + gamma * w[s, a] * nu[s]
    (I - gamma * P_w^T) nu = c,   P_w[s, s'] = sum_{a, o: succ[s,o] = s'} w[s, a] P[s, a, o]
                                   c[s']     = sum_{s, a, o: succ[s,o] = s'} P[s, a, o] g[s, a]

P_w has at most five non-zeros per row; the system is solved iteratively (BiCGSTAB on
the transpose of the same CSR matrix the Newton solver of :mod:`.planning` uses,
warm-started), so time and memory are linear in states x actions x outcomes.  The
parameter gradients are then

    dJ/dp[k, a, o] = gamma * sum_{s: tile(s) = k} lambda[s, a] V(succ[s, o])   (2.13)
    dJ/dR[s]       = sum_a lambda[s, a].

The work is done in the layout of :class:`~.planning.BellmanKernel` (states grouped by
tile type, action-major arrays), where the sum over ``tile(s) = k`` is one small GEMM.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .planning import DENSE_MAX_STATES, BellmanKernel, StateLayout, compiled_solve, ell_structure, policy, solve_linear


@dataclass
class AdjointResult:
    """Gradients of J through the fixed point.

    Attributes:
        grad_p: (K, A, O) dJ/dp through Q* (add the direct terms yourself).
        grad_R: (S,) dJ/dR through Q*.
        lam: (S, A) adjoint variables; nu: (S,) reduced adjoint (warm start).
        iterations: Krylov iterations of the solve.
    """

    grad_p: np.ndarray
    grad_R: np.ndarray
    lam: np.ndarray
    nu: np.ndarray
    iterations: int


@dataclass
class KernelAdjoint:
    """:func:`adjoint_in_layout`'s result in layout order.

    Attributes:
        grad_p: (G, A, O) dJ/dp per group of the layout (= per tile type).
        grad_R: (S,) dJ/dR in layout order; lam: (A, S); nu: (S,); iterations.
    """

    grad_p: np.ndarray
    grad_R: np.ndarray
    lam: np.ndarray
    nu: np.ndarray
    iterations: int


def weighted_transition_matrix(w: np.ndarray, P: np.ndarray, succ: np.ndarray) -> sp.csr_matrix:
    """``P_w[s, s'] = sum_{a, o: succ[s, o] = s'} w[s, a] P[s, a, o]`` as CSR (S x S), for
    per-state ``P`` (S, A, O) and ``w`` (S, A) (the module docstring's reduced system)."""
    S, O = succ.shape
    values = np.einsum("sa,sao->so", w, P)
    rows = np.repeat(np.arange(S), O)
    return sp.csr_matrix((values.reshape(-1), (rows, succ.reshape(-1))), shape=(S, S))


def adjoint_in_layout(
    kernel: BellmanKernel,
    *,
    Q: np.ndarray,
    V: np.ndarray,
    pi: np.ndarray,
    g_Q: np.ndarray,
    beta: float,
    backup: str,
    nu0: np.ndarray | None = None,
    rtol: float = 1e-11,
    precond_t: Callable[[np.ndarray], np.ndarray] | None = None,
) -> KernelAdjoint:
    """Back-propagate ``g_Q[a, i] = dJ/dQ*`` through the fixed point in the kernel's layout.

    ``Q``, ``pi``, ``g_Q`` are action-major (A, S) and ``V`` (S,), all in layout order
    (as :func:`~.planning.solve_kernel` returns them).  One sparse solve with
    ``(I - gamma P_w)^T`` to relative residual ``rtol`` (1e-11: the gradient is then
    accurate to about 1e-10 relative, far below what L-BFGS or a finite-difference
    check resolves), right-preconditioned by ``precond_t`` (~ the inverse transpose of a
    nearby system matrix) if given; see the module docstring for the equations.
    """
    gamma = kernel.gamma
    succ_t = kernel.layout.succ_t
    S = V.size
    w = kernel.weights(Q, V, pi, beta, backup)
    # c[s'] = sum_{s, o: succ[s, o] = s'} sum_a P[s, a, o] g[s, a]
    c = kernel.scatter_outcomes(g_Q)
    if np.any(c):
        nu, iterations = kernel.solve_system(w, c, transpose=True, x0=nu0, atol=rtol * float(np.linalg.norm(c)), precond=precond_t)
    else:
        nu, iterations = np.zeros(S), 0
    lam = g_Q + gamma * w * nu
    V_next = np.take(V, succ_t)  # (O, S)
    grad_p = np.stack([gamma * (lam[:, sl] @ V_next[:, sl].T) for sl in kernel.slices])
    return KernelAdjoint(grad_p, lam.sum(axis=0), lam, nu, iterations)


@dataclass
class ForwardSensitivities:
    """Forward-mode derivatives of the fixed point (layout order).

    Attributes:
        D: (S, P) direct term of eq. 2.13 for parameter j at the action it moves.
        dV: (S, P) ``dV*(i) / dtheta_j``.
        solve, solve_t: ``x -> (I - gamma P_w)^-1 x`` and ``x -> (I - gamma P_w)^-T x`` by
            the same factorisation (they precondition nearby Newton and adjoint solves).
    """

    D: np.ndarray
    dV: np.ndarray
    solve: Callable[[np.ndarray], np.ndarray]
    solve_t: Callable[[np.ndarray], np.ndarray]


def _reduced(rhs: np.ndarray, O: int) -> np.ndarray:
    """The right-hand sides without the last logit of each softmax row: (S, P) -> (S, P (O-1) / O)."""
    return np.ascontiguousarray(rhs.reshape(rhs.shape[0], -1, O)[:, :, : O - 1].reshape(rhs.shape[0], -1))


def _complete_rows(x: np.ndarray, O: int) -> np.ndarray:
    """Solutions for every logit from :func:`_reduced`'s: the last of each row is minus the sum
    of the others, since a row's right-hand sides sum to zero (a shift of all its logits
    changes nothing)."""
    rows = np.asarray(x).reshape(x.shape[0], -1, O - 1)
    return np.concatenate([rows, -rows.sum(axis=2, keepdims=True)], axis=2).reshape(x.shape[0], -1)


LU_MAX_STATES = 2**17
"""Above this many states :func:`forward_value_sensitivities` (``method="auto"``) solves by
BiCGSTAB instead of a sparse LU: the LU's fill (and its time) grows faster than S, while a
Krylov solve costs tens of sparse mat-vecs."""
KRYLOV_RTOL = 1e-6
"""Relative residual of each Krylov solve of :func:`forward_value_sensitivities`: the
sensitivities feed the Laplace uncertainty, not the gradient, so they need no tighter
solve: the Hessian from Krylov sensitivities agrees with the sparse LU's to this relative
tolerance (``test/core/test_laplace.py``)."""
KRYLOV_THREADS = max(1, min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)))
"""Worker threads over the independent right-hand sides of the Krylov solves (numpy's
vector loops and scipy's sparse mat-vec release the GIL; the solves are bound by memory
bandwidth, so more than a few threads gain nothing)."""
SENSITIVITY_METHODS = ("auto", "lu", "krylov")
ColumnSolver = Callable[[sp.csr_matrix, np.ndarray], np.ndarray]
"""``(A, X) -> A^-1 X``, X (S,) or (S, m): a Krylov solver of :func:`forward_value_sensitivities`
(:func:`~.implicit_torch.torch_krylov` on a torch device)."""


def forward_value_sensitivities(
    kernel: BellmanKernel,
    *,
    Q: np.ndarray,
    V: np.ndarray,
    pi: np.ndarray,
    beta: float,
    backup: str,
    method: str = "lu",
    column_solver: ColumnSolver | None = None,
) -> ForwardSensitivities:
    """``dV*/dtheta_j`` for every logit ``theta_j = theta[k, b, o']`` by forward mode.

    Herman et al.'s soft-Q gradient (eq. 2.13-2.14): the direct term of eq. 2.13 is
    non-zero only on the states of tile type k and action b,

        D_j[a, i] = [a = b, i in k] gamma p[k, b, o'] (V(succ[i, o']) - sum_o p[k, b, o] V(succ[i, o])),

    and eq. 2.14 makes ``dV_j = w . dQ_j`` solve ``(I - gamma P_w) dV_j = sum_a w D_j``.
    A row's right-hand sides sum to zero (the softmax's shift invariance), so only
    ``O - 1`` of each row's ``O`` are solved and the last solution is minus their sum.
    ``method``: "lu" puts the right-hand sides through one sparse LU
    (COLAMD ordering); "krylov" solves each by BiCGSTAB to :data:`KRYLOV_RTOL` (memory
    and time linear in S; :data:`KRYLOV_THREADS` at a time); "auto" takes the LU up to :data:`LU_MAX_STATES` states.  The
    result is dense in the parameters: memory S * P (used for the uncertainty, not for
    gradients).  ``column_solver`` replaces the Krylov branch's
    per-column BiCGSTAB, in ``solve`` / ``solve_t`` too: on a torch device
    (:func:`~.estimators.laplace.krylov_solver`) all columns by one batched BiCGSTAB
    (:func:`~.implicit_torch.torch_krylov`, to the same :data:`KRYLOV_RTOL`); the dense
    and LU branches stay numpy.
    """
    if method not in SENSITIVITY_METHODS:
        raise ValueError(f"method must be one of {', '.join(SENSITIVITY_METHODS)}, got {method!r}")
    gamma = kernel.gamma
    A_n, O = kernel.tables.shape[1], kernel.tables.shape[2]
    G = kernel.tables.shape[0]
    S = V.size
    w = kernel.weights(Q, V, pi, beta, backup)
    V_next = np.take(V, kernel.layout.succ_t)  # (O, S)
    D = np.zeros((S, G * A_n * O))
    rhs = np.zeros((S, G * A_n * O))
    for g, sl in enumerate(kernel.slices):
        if sl.stop <= sl.start:
            continue
        p = kernel.tables[g]  # (A, O)
        mean = p @ V_next[:, sl]  # (A, S_g): sum_o p[b, o] V(succ[i, o])
        for b in range(A_n):
            cols = slice((g * A_n + b) * O, (g * A_n + b + 1) * O)
            d = gamma * p[b][None, :] * (V_next[:, sl].T - mean[b][:, None])  # (S_g, O)
            D[sl, cols] = d
            rhs[sl, cols] = w[b, sl][:, None] * d
    M = kernel.system_matrix(w)
    if method == "auto":
        method = "lu" if S <= LU_MAX_STATES else "krylov"
    if S <= DENSE_MAX_STATES:
        dense = M.toarray()
        dV = _complete_rows(np.linalg.solve(dense, _reduced(rhs, O)), O)

        def solve(x: np.ndarray) -> np.ndarray:
            return np.asarray(np.linalg.solve(dense, x))

        def solve_t(x: np.ndarray) -> np.ndarray:
            return np.asarray(np.linalg.solve(dense.T, x))
    elif method == "lu":
        lu = spla.splu(sp.csc_matrix(M), permc_spec="COLAMD")
        dV = _complete_rows(lu.solve(_reduced(rhs, O)), O)

        def solve(x: np.ndarray) -> np.ndarray:
            return np.asarray(lu.solve(x))

        def solve_t(x: np.ndarray) -> np.ndarray:
            return np.asarray(lu.solve(x, trans="T"))
    else:
        M_t = M.T.tocsr()
        ell: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # the ELL form of M and M_t, built once each

        def krylov(A: sp.csr_matrix, x: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=np.float64)
            cols = x.reshape(S, -1)
            out = np.zeros_like(cols)
            jit = kernel.jit
            if jit is not None:  # the compiled BiCGSTAB, on A's ELL form
                if id(A) not in ell:
                    entry, column = ell_structure(A.indices, A.indptr)
                    ell[id(A)] = (jit.take(np.append(A.data, 0.0), entry), column)
                d, column = ell[id(A)]

            def one(j: int) -> None:
                b = np.ascontiguousarray(cols[:, j])
                norm = float(np.linalg.norm(b))
                if norm > 0 and jit is not None:
                    out[:, j] = compiled_solve(jit, d, column, b, x0=None, atol=KRYLOV_RTOL * norm)[0]
                elif norm > 0:
                    out[:, j] = solve_linear(A, b, x0=None, atol=KRYLOV_RTOL * norm)[0]

            if KRYLOV_THREADS > 1 and cols.shape[1] > 1:
                with ThreadPoolExecutor(max_workers=KRYLOV_THREADS) as pool:
                    list(pool.map(one, range(cols.shape[1])))
            else:
                for j in range(cols.shape[1]):
                    one(j)
            return out.reshape(x.shape)

        solve_columns = krylov if column_solver is None else column_solver
        dV = _complete_rows(solve_columns(M, _reduced(rhs, O)), O)
        del rhs

        def solve(x: np.ndarray) -> np.ndarray:
            return solve_columns(M, x)

        def solve_t(x: np.ndarray) -> np.ndarray:
            return solve_columns(M_t, x)

    return ForwardSensitivities(D, dV, solve, solve_t)


def forward_sensitivities(kernel: BellmanKernel, *, Q: np.ndarray, V: np.ndarray, pi: np.ndarray, beta: float, backup: str) -> np.ndarray:
    """``dQ[a, i, j] = dQ*(a, i) / dtheta_j`` (A, S, P) in layout order: forward mode,
    ``dQ_j = D_j + gamma P dV_j`` with :func:`forward_value_sensitivities`."""
    fwd = forward_value_sensitivities(kernel, Q=Q, V=V, pi=pi, beta=beta, backup=backup)
    A_n, O = kernel.tables.shape[1], kernel.tables.shape[2]
    dVn = fwd.dV[kernel.layout.succ_t]  # (O, S, P)
    dQ = np.empty((A_n, V.size, fwd.dV.shape[1]))
    for g, sl in enumerate(kernel.slices):
        dQ[:, sl, :] = np.einsum("ao,osp->asp", kernel.gamma * kernel.tables[g], dVn[:, sl, :])
        for b in range(A_n):
            cols = slice((g * A_n + b) * O, (g * A_n + b + 1) * O)
            dQ[b, sl, cols] += fwd.D[sl, cols]
    return dQ


def implicit_gradient(
    *,
    Q: np.ndarray,
    V: np.ndarray,
    P: np.ndarray,
    succ: np.ndarray,
    tile_of_state: np.ndarray,
    n_tile_types: int,
    g_Q: np.ndarray,
    beta: float,
    gamma: float,
    backup: str,
    nu0: np.ndarray | None = None,
    kernels: str | None = None,
) -> AdjointResult:
    """Back-propagate ``g_Q = dJ/dQ*`` (S, A) through the soft Bellman fixed point.

    Implements the adjoint system in this module's docstring; one sparse solve.  ``P``
    must be ``p[tile_of_state]`` for some per-tile-type ``p`` (K, A, O).  Arrays in and
    out are in state order; the work is done by :func:`adjoint_in_layout` (``kernels``: which
    path, :data:`~.planning.KERNELS`).
    """
    tile = np.asarray(tile_of_state, dtype=np.int64)
    layout = StateLayout.from_groups(tile, succ, n_tile_types)
    A, O = P.shape[1], P.shape[2]
    tables = np.zeros((n_tile_types, A, O))
    present = np.flatnonzero(np.bincount(tile, minlength=n_tile_types))
    first = layout.order[layout.bounds[present]]
    tables[present] = P[first]
    if not np.array_equal(P, tables[tile]):
        raise ValueError(
            "implicit_gradient needs P = p[tile_of_state] (one outcome table per tile type); per-state dynamics need a per-state adjoint"
        )
    kernel = BellmanKernel(layout, tables, np.zeros(tile.size), gamma, kernels=kernels)
    pi = policy(Q, beta)
    res = adjoint_in_layout(
        kernel,
        Q=kernel.from_states(Q),
        V=kernel.from_states(V),
        pi=kernel.from_states(pi),
        g_Q=kernel.from_states(g_Q),
        beta=beta,
        backup=backup,
        nu0=None if nu0 is None else kernel.from_states(nu0),
    )
    return AdjointResult(res.grad_p, kernel.to_states(res.grad_R), kernel.to_states(res.lam), kernel.to_states(res.nu), res.iterations)


def softmax_backward(probs: np.ndarray, grad_p: np.ndarray) -> np.ndarray:
    """Chain rule through ``p = softmax(theta)`` on the last axis: dJ/dtheta."""
    return probs * (grad_p - np.sum(probs * grad_p, axis=-1, keepdims=True))
