"""Reference ED gradients for the benchmark: the two naive methods ours is compared with.

Both compute the same J (eq. 2.10 + log prior, :class:`~irld_ros.core.estimators.objective.EDObjective`)
and dJ/dtheta in the softmax logits:

- :func:`dense_forward_gradient` -- Herman et al.'s soft-Q gradient iteration (thesis
  eq. 2.12-2.14): the dense sensitivity ``dQ[s, a, j] = dQ*(s, a) / dtheta_j`` for every
  parameter j, i.e. one linear system per parameter, iterated "as with Q-learning"
  (all P systems side by side) to the same tolerance as value iteration.  Memory is
  ``S * A * P`` per copy.
- :func:`unrolled_gradient` -- torch autograd through value iteration unrolled for as
  many backups as plain iteration needs to reach the tolerance.  Memory grows with the
  number of backups (the tape keeps every iterate).

These are references, written for clarity rather than speed, but vectorised so that
the comparison is fair (no Python loop over states or parameters).
"""

from __future__ import annotations

import math

import numpy as np

from irld_ros.core.dynamics import LOG_FLOOR, outcome_probs
from irld_ros.core.estimators import IRLDProblem, SufficientStats
from irld_ros.core.estimators.objective import action_log_likelihood, transition_log_likelihood
from irld_ros.core.planning import soft_value_iteration, value_jacobian


def dense_forward_gradient(
    problem: IRLDProblem, stats: SufficientStats, theta: np.ndarray, *, tol: float | None = None, max_iter: int = 10_000
) -> tuple[float, np.ndarray, int]:
    """J and dJ/dtheta (K, 5, 5) by the soft-Q gradient iteration; also its iterations.

    ``dQ_j <- D_j + gamma sum_o P[s, a, o] sum_a' w[s', a'] dQ_j[s', a']`` (eq. 2.13-2.14)
    with the direct term ``D_j[s, a] = gamma sum_o dP[s, a, o]/dtheta_j V(succ[s, o])``,
    iterated for all P = K * 25 parameters at once until the sup-norm bound
    ``gamma / (1 - gamma) * max |change|`` is below ``tol`` (default: the problem's
    ``vi_tol``); then ``dJ/dtheta_j = sum_{s,a} dJ/dQ[s, a] dQ_j[s, a] + direct terms``.
    """
    c = problem.config
    tol = c.vi_tol if tol is None else tol
    probs = outcome_probs(theta)
    K, A, O = probs.shape
    tile, succ = problem.tile, problem.succ
    P = probs[tile]  # (S, A, O)
    vi = soft_value_iteration(problem.R, P, succ, beta=c.beta, gamma=c.gamma, backup=c.backup, tol=tol)
    w = value_jacobian(vi.Q, vi.V, c.beta, c.backup)
    S = P.shape[0]
    n_params = K * A * O
    # dp[k, a, o] / dtheta[k, a, o'] = p_o (delta_oo' - p_o')  ->  D[s, a, (k, a, o')] for k = tile(s)
    V_next = vi.V[succ]  # (S, O)
    mean = np.einsum("sao,so->sa", P, V_next)  # (S, A)
    D = np.zeros((S, A, n_params))
    cols = (tile[:, None, None] * A + np.arange(A)[None, :, None]) * O + np.arange(O)[None, None, :]  # (S, A, O)
    d = c.gamma * P * (V_next[:, None, :] - mean[:, :, None])  # (S, A, O'): the direct term per logit o'
    np.put_along_axis(D, cols, d, axis=2)
    dQ = np.zeros_like(D)
    bound = c.gamma / (1.0 - c.gamma)
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        dV = np.einsum("sa,sap->sp", w, dQ)  # (S, P)
        dQ_new = D + c.gamma * np.einsum("sao,sop->sap", P, dV[succ])
        change = float(np.max(np.abs(dQ_new - dQ)))
        dQ = dQ_new
        if change * bound <= tol:
            break
    l_pi, g_Q = action_log_likelihood(vi.pi, stats, c.beta)
    l_T, g_T = transition_log_likelihood(probs, stats)
    grad = np.einsum("sa,sap->p", g_Q, dQ).reshape(K, A, O) + g_T + problem.prior.grad_logits(probs)
    return l_pi + l_T + problem.prior.log_prob(probs), grad, iterations


def unrolled_backups(problem: IRLDProblem, *, tol: float | None = None) -> int:
    """Backups after which plain iteration from Q = 0 is within ``tol`` of the fixed point."""
    c = problem.config
    tol = c.vi_tol if tol is None else tol
    scale = max(1.0, float(np.max(np.abs(problem.R)))) / (1.0 - c.gamma) + math.log(5) / (c.beta * (1.0 - c.gamma))
    return int(math.ceil(math.log(tol * (1.0 - c.gamma) / scale) / math.log(c.gamma)))


def unrolled_gradient(
    problem: IRLDProblem, stats: SufficientStats, theta: np.ndarray, *, backups: int | None = None
) -> tuple[float, np.ndarray, int]:
    """J and dJ/dtheta (K, 5, 5) by autograd through ``backups`` unrolled backups (eq. 2.8)."""
    import torch

    c = problem.config
    T = unrolled_backups(problem) if backups is None else backups
    dt = torch.float64
    th = torch.tensor(theta, dtype=dt, requires_grad=True)
    probs = torch.softmax(th, dim=-1)
    tile = torch.as_tensor(problem.tile)
    succ = torch.as_tensor(problem.succ)
    P = probs[tile]  # (S, A, O)
    R = torch.as_tensor(problem.R, dtype=dt)
    A = P.shape[1]
    Q = torch.zeros(P.shape[0], A, dtype=dt)

    def soft(Q: torch.Tensor) -> torch.Tensor:
        if c.backup == "boltzmann":
            return (torch.softmax(c.beta * Q, dim=1) * Q).sum(dim=1)
        V = torch.logsumexp(c.beta * Q, dim=1) / c.beta
        return V - math.log(A) / c.beta if c.backup == "mellowmax" else V

    for _ in range(T):
        Q = R[:, None] + c.gamma * torch.einsum("sao,so->sa", P, soft(Q)[succ])
    log_pi = torch.log_softmax(c.beta * Q, dim=1)
    N = torch.as_tensor(stats.action_counts, dtype=dt)
    l_pi = (N * log_pi).sum()
    p = probs[torch.as_tensor(stats.group_k), torch.as_tensor(stats.group_a)]
    q = (p * torch.as_tensor(stats.group_mask, dtype=dt)).sum(dim=1)
    l_T = (torch.as_tensor(stats.group_count, dtype=dt) * torch.log(torch.clamp(q, min=LOG_FLOOR))).sum()
    mean = torch.as_tensor(problem.prior.mean, dtype=dt)
    l_prior = problem.prior.strength * (mean * torch.log(torch.clamp(probs, min=LOG_FLOOR))).sum()
    J = l_pi + l_T + l_prior
    J.backward()
    assert th.grad is not None
    return float(J.detach()), th.grad.numpy().copy(), T


def forward_lu_gradient(problem: IRLDProblem, stats: SufficientStats, theta: np.ndarray) -> tuple[float, np.ndarray]:
    """J and dJ/dtheta by forward mode with one shared sparse LU (the strongest forward
    baseline: one factorisation, P triangular solves; core's ``forward_sensitivities``)."""
    from irld_ros.core.estimators.objective import EDObjective
    from irld_ros.core.implicit import forward_sensitivities

    c = problem.config
    obj = EDObjective(problem, stats)
    out = obj(theta, need_grad=False)
    probs = outcome_probs(theta)
    kernel = obj.kernel(probs)
    Q_l, V_l, pi_l = kernel.from_states(out.vi.Q), kernel.from_states(out.vi.V), kernel.from_states(out.vi.pi)
    dQ = forward_sensitivities(kernel, Q=Q_l, V=V_l, pi=pi_l, beta=c.beta, backup=c.backup)  # (A, S, P) layout
    _, g_Q = action_log_likelihood(out.vi.pi, stats, c.beta)
    g_Q_l = kernel.from_states(g_Q)
    l_T, g_T = transition_log_likelihood(probs, stats)
    grad = np.einsum("as,asp->p", g_Q_l, dQ).reshape(probs.shape) + g_T + problem.prior.grad_logits(probs)
    return out.value, grad
