"""MLE baseline: dynamics from observed transition counts plus the prior.

Maximises ``L_T(theta) + log p(theta)`` (eq. 3.6 with the Dirichlet prior), ignoring
the actions.  With one-hot outcome masks the maximiser is closed-form,
``p = (n + c * mean) / (N + c)``; walls (outcomes that reach the same cell) need the
numeric optimum, so both use the same L-BFGS path.  A tile type that was never visited
gets exactly the prior: the MLE cannot learn unobserved dynamics.
"""

from __future__ import annotations

import time

import numpy as np

from ..demos import Transitions
from ..dynamics import logits_from_probs, outcome_probs
from .base import Estimate, IRLDProblem, SufficientStats
from .fitting import assemble_estimate, lbfgs_maximize
from .objective import transition_log_likelihood


def count_estimate(problem: IRLDProblem, stats: SufficientStats) -> np.ndarray:
    """Closed-form ``(n + c mean) / (N + c)`` with ambiguous (wall) counts split evenly."""
    prior = problem.prior
    counts = prior.strength * prior.mean.copy()
    share = stats.group_mask / stats.group_mask.sum(axis=1, keepdims=True)
    np.add.at(counts, (stats.group_k, stats.group_a), stats.group_count[:, None] * share)
    total = counts.sum(axis=-1, keepdims=True)
    uniform = np.full_like(counts, 1.0 / counts.shape[-1])
    return np.where(total > 0, counts / np.where(total > 0, total, 1.0), uniform)


def mle_objective(problem: IRLDProblem, stats: SufficientStats, theta: np.ndarray) -> tuple[float, np.ndarray, dict[str, float]]:
    """``L_T + log prior`` and its gradient in theta."""
    probs = outcome_probs(theta)
    l_T, g_T = transition_log_likelihood(probs, stats)
    l_prior = problem.prior.log_prob(probs)
    terms = {"action": 0.0, "transition": l_T, "prior": l_prior, "total": l_T + l_prior}
    return terms["total"], g_T + problem.prior.grad_logits(probs), terms


class MLEEstimator:
    """Transition-count MLE with the Dirichlet prior (the thesis's baseline)."""

    name = "mle"

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Estimate dynamics from transitions alone (the actions are not used)."""
        t0 = time.perf_counter()
        stats = SufficientStats.from_transitions(problem.tile_map, data)
        theta0 = logits_from_probs(count_estimate(problem, stats))
        shape = theta0.shape

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            value, grad, _ = mle_objective(problem, stats, x.reshape(shape))
            return value, grad.reshape(-1)

        res = lbfgs_maximize(fun, theta0.reshape(-1), max_iter=problem.config.max_iter)
        theta = res.x.reshape(shape)
        _, _, terms = mle_objective(problem, stats, theta)
        return assemble_estimate(
            self.name,
            problem,
            theta,
            grad_theta=lambda t: mle_objective(problem, stats, t)[1],
            terms=terms,
            reward=problem.R,
            iterations=int(res.nit),
            converged=bool(res.success),
            message=str(res.message),
            t0=t0,
            Q0=None if warm_start is None else warm_start.Q,
        )
