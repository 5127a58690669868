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
the sparse matrix, warm-started), so the cost is linear in states x actions x outcomes.
The parameter gradients are then

    dJ/dp[k, a, o] = gamma * sum_{s: tile(s) = k} lambda[s, a] V(succ[s, o])   (2.13)
    dJ/dR[s]       = sum_a lambda[s, a].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .planning import value_jacobian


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


def weighted_transition_matrix(w: np.ndarray, P: np.ndarray, succ: np.ndarray) -> sp.csr_matrix:
    """``P_w[s, s'] = sum_{a, o: succ[s, o] = s'} w[s, a] P[s, a, o]`` as CSR (S x S)."""
    S, O = succ.shape
    values = np.einsum("sa,sao->so", w, P)
    rows = np.repeat(np.arange(S), O)
    return sp.csr_matrix((values.reshape(-1), (rows, succ.reshape(-1))), shape=(S, S))


def solve_adjoint_states(P_w: sp.csr_matrix, c: np.ndarray, gamma: float, *, nu0: np.ndarray | None = None, rtol: float = 1e-13) -> tuple[np.ndarray, int]:
    """Solve ``(I - gamma P_w^T) nu = c`` iteratively (BiCGSTAB, direct fallback)."""
    S = c.shape[0]
    A = (sp.identity(S, format="csr") - gamma * P_w.T).tocsr()
    if not np.any(c):
        return np.zeros(S), 0
    count = [0]

    def _cb(_: np.ndarray) -> None:
        count[0] += 1

    nu, info = spla.bicgstab(A, c, x0=nu0, rtol=rtol, atol=0.0, maxiter=10 * S + 1000, callback=_cb)
    if info != 0 or not np.all(np.isfinite(nu)):
        nu = spla.spsolve(A.tocsc(), c)
    return np.asarray(nu), count[0]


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
) -> AdjointResult:
    """Back-propagate ``g_Q = dJ/dQ*`` (S, A) through the soft Bellman fixed point.

    Implements the adjoint system in this module's docstring; one sparse solve.
    """
    S, A, O = P.shape
    w = value_jacobian(Q, V, beta, backup)
    c = np.bincount(succ.reshape(-1), weights=np.einsum("sao,sa->so", P, g_Q).reshape(-1), minlength=S)
    P_w = weighted_transition_matrix(w, P, succ)
    nu, iterations = solve_adjoint_states(P_w, c, gamma, nu0=nu0)
    lam = g_Q + gamma * w * nu[:, None]
    V_next = V[succ]  # (S, O)
    per_state = gamma * lam[:, :, None] * V_next[:, None, :]  # (S, A, O)
    grad_p = np.zeros((n_tile_types, A * O))
    np.add.at(grad_p, tile_of_state, per_state.reshape(S, A * O))
    return AdjointResult(grad_p.reshape(n_tile_types, A, O), lam.sum(axis=1), lam, nu, iterations)


def softmax_backward(probs: np.ndarray, grad_p: np.ndarray) -> np.ndarray:
    """Chain rule through ``p = softmax(theta)`` on the last axis: dJ/dtheta."""
    return probs * (grad_p - np.sum(probs * grad_p, axis=-1, keepdims=True))
