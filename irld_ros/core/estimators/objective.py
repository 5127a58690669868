"""The ED / SERD log-likelihood (eq. 2.9-2.10) and its exact gradient (eq. 2.12-2.14).

    J(theta) = sum_{(s,a)} log pi_theta(a | s)          "action"      (L_pi, eq. 3.7)
             + sum_{(s,a,s')} log T_theta(s' | s, a)    "transition"  (L_T, eq. 3.6)
             + log p(theta)                              "prior"

pi_theta comes from the soft Bellman fixed point under T_theta, so dJ/dtheta goes
through Q* by the adjoint of :mod:`irld_ros.core.implicit`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics import LOG_FLOOR, outcome_probs, state_outcome_probs
from ..implicit import AdjointResult, implicit_gradient, softmax_backward
from ..planning import SoftVIResult
from .base import IRLDProblem, SufficientStats


def transition_log_likelihood(probs: np.ndarray, stats: SufficientStats) -> tuple[float, np.ndarray]:
    """``L_T = sum_g n_g log sum_{o in mask_g} p[k_g, a_g, o]`` and dL_T/dtheta (K, 5, 5).

    Outcomes that reach the same cell (walls) are summed, so T_theta(s'|s,a) is exact.
    """
    grad = np.zeros_like(probs)
    if stats.group_count.size == 0:
        return 0.0, grad
    p = probs[stats.group_k, stats.group_a]  # (G, O)
    q = np.sum(p * stats.group_mask, axis=1)
    value = float(np.sum(stats.group_count * np.log(np.maximum(q, LOG_FLOOR))))
    # d log q / d theta_o = mask_o p_o / q - p_o  (softmax chain rule)
    g = stats.group_count[:, None] * (stats.group_mask * p / np.maximum(q, LOG_FLOOR)[:, None] - p)
    np.add.at(grad, (stats.group_k, stats.group_a), g)
    return value, grad


def action_log_likelihood(pi: np.ndarray, stats: SufficientStats, beta: float) -> tuple[float, np.ndarray]:
    """``L_pi = sum_{s,a} N[s,a] log pi(a|s)`` and ``g_Q = dL_pi/dQ`` (eq. 2.12).

    ``d log pi(a|s) / dQ(s, b) = beta * (1[a = b] - pi(b|s))``, so
    ``g_Q[s, b] = beta * (N[s, b] - N[s] pi(b|s))``.
    """
    N = stats.action_counts
    value = float(np.sum(N * np.log(np.maximum(pi, 1e-300))))
    g_Q = beta * (N - N.sum(axis=1, keepdims=True) * pi)
    return value, g_Q


@dataclass
class ObjectiveValue:
    """J and its gradients at one theta (and reward)."""

    value: float
    terms: dict[str, float]
    grad_theta: np.ndarray
    grad_R: np.ndarray | None
    vi: SoftVIResult
    adjoint: AdjointResult | None


class EDObjective:
    """J(theta[, R]) for fixed data, warm-starting Q* and the adjoint between calls.

    The object owns the warm-start state; its maths is in the pure functions above.
    """

    def __init__(self, problem: IRLDProblem, stats: SufficientStats, *, with_action: bool = True, Q0: np.ndarray | None = None) -> None:
        self.problem = problem
        self.stats = stats
        self.with_action = with_action
        self.Q = Q0
        self.nu: np.ndarray | None = None
        self.evaluations = 0

    def __call__(self, theta: np.ndarray, R: np.ndarray | None = None, *, need_grad: bool = True) -> ObjectiveValue:
        """Evaluate J (eq. 2.10 + log prior) and, if asked, its exact gradient."""
        pb, c = self.problem, self.problem.config
        self.evaluations += 1
        probs = outcome_probs(theta)
        l_T, g_T = transition_log_likelihood(probs, self.stats)
        l_prior = pb.prior.log_prob(probs)
        g_prior = pb.prior.grad_logits(probs)
        vi = pb.solve(probs, R=R, Q0=self.Q)
        self.Q = vi.Q
        terms = {"transition": l_T, "prior": l_prior, "action": 0.0}
        grad = g_T + g_prior
        grad_R = None
        adjoint = None
        if self.with_action:
            l_pi, g_Q = action_log_likelihood(vi.pi, self.stats, c.beta)
            terms["action"] = l_pi
            if need_grad:
                adjoint = implicit_gradient(
                    Q=vi.Q,
                    V=vi.V,
                    P=state_outcome_probs(probs, pb.tile),
                    succ=pb.succ,
                    tile_of_state=pb.tile,
                    n_tile_types=probs.shape[0],
                    g_Q=g_Q,
                    beta=c.beta,
                    gamma=c.gamma,
                    backup=c.backup,
                    nu0=self.nu,
                )
                self.nu = adjoint.nu
                grad = grad + softmax_backward(probs, adjoint.grad_p)
                grad_R = adjoint.grad_R
        terms["total"] = terms["action"] + terms["transition"] + terms["prior"]
        return ObjectiveValue(terms["total"], terms, grad, grad_R, vi, adjoint)
