"""SERD: Simultaneous Estimation of Rewards and Dynamics (Herman et al.; thesis 2.3).

Maximises the same likelihood as ED over the dynamics logits *and* a per-cell reward,

    J(theta, R) = sum log pi_{theta,R}(a|s) + sum log T_theta(s'|s,a)
                  + log p(theta) - |R|^2 / (2 sigma^2),

with the gradient in R from the same adjoint (dJ/dR[s] = sum_a lambda[s, a]).  The
zero-mean Gaussian prior fixes the reward's shift/scale ambiguity.  The map's reward is
*not* used: SERD is the baseline that does not know the goal.
"""

from __future__ import annotations

import time

import numpy as np

from ..demos import Transitions
from ..dynamics import logits_from_probs
from .base import Estimate, IRLDProblem, SufficientStats
from .fitting import PRECONDITIONER_FLOOR, assemble_estimate, lbfgs_maximize, stats_preconditioner
from .mle import count_estimate
from .objective import EDObjective


class SERDEstimator:
    """Joint reward and dynamics estimation with exact implicit gradients."""

    name = "serd"

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Maximise J(theta, R) from the MLE dynamics and a zero reward."""
        t0 = time.perf_counter()
        stats = SufficientStats.from_transitions(problem.tile_map, data)
        S = problem.tile_map.n_states
        sigma2 = problem.config.reward_prior_std**2
        if warm_start is not None and warm_start.method == self.name and warm_start.reward.shape == (S,):
            theta0, R0, Q0 = warm_start.theta, warm_start.reward, warm_start.Q
        else:
            theta0, R0, Q0 = logits_from_probs(count_estimate(problem, stats)), np.zeros(S), None
        objective = EDObjective(problem, stats, Q0=Q0)
        shape, n_theta = theta0.shape, theta0.size

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            R = x[n_theta:]
            out = objective(x[:n_theta].reshape(shape), R)
            assert out.grad_R is not None
            value = out.value - float(R @ R) / (2 * sigma2)
            return value, np.concatenate([out.grad_theta.reshape(-1), out.grad_R - R / sigma2])

        # Whitened like ED (fitting.py): the logits by the curvature of L_T + prior, each
        # reward R[s] by its prior curvature plus the visits of s (a proxy for the action
        # likelihood's curvature there); it stops by the same rule as ED.
        scale = np.concatenate(
            [
                stats_preconditioner(stats, theta0, problem.prior.strength),
                np.sqrt(1.0 / sigma2 + PRECONDITIONER_FLOOR + stats.action_counts.sum(axis=1)),
            ]
        )
        res = lbfgs_maximize(fun, np.concatenate([theta0.reshape(-1), R0]), max_iter=problem.config.max_iter, scale=scale)
        theta, R = res.x[:n_theta].reshape(shape), res.x[n_theta:]
        final = objective(theta, R, need_grad=False)
        terms = dict(final.terms)
        terms["reward_prior"] = -float(R @ R) / (2 * sigma2)
        terms["total"] += terms["reward_prior"]
        return assemble_estimate(
            self.name,
            problem,
            theta,
            grad_theta=lambda t: objective(t, R).grad_theta,
            terms=terms,
            reward=R,
            iterations=int(res.nit),
            converged=bool(res.success),
            message=str(res.message),
            t0=t0,
            Q0=final.vi.Q,
            extra={"evaluations": objective.evaluations},
        )
