"""ED: Estimation of Dynamics with the reward known (thesis 2.2, eq. 2.8-2.14).

theta* = argmax_theta  sum log pi_theta(a|s) + sum log T_theta(s'|s,a) + log p(theta)

pi_theta is the Boltzmann policy of the soft Bellman fixed point under T_theta; the
exact gradient goes through that fixed point by one adjoint solve
(:mod:`irld_ros.core.implicit`).  Optimised with L-BFGS from the MLE estimate (as the
thesis's Algorithm 1 starts from theta <- MLE) or from a warm start; a warm start
that carries its Laplace Hessian (``extra["neg_hessian"]``) also whitens the L-BFGS
coordinates with it, so an online update after a few new transitions takes a handful
of iterations.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import OptimizeResult

from ..demos import Transitions
from ..dynamics import logits_from_probs, outcome_probs
from ..gridworld import N_OUTCOMES, STAY
from .base import Estimate, IRLDProblem, SufficientStats
from .fitting import assemble_estimate, hessian_preconditioner, lbfgs_maximize, stats_preconditioner
from .mle import count_estimate
from .objective import EDObjective


def lse_continuation(problem: IRLDProblem) -> IRLDProblem:
    """The same problem with the log-sum-exp backup (2.4), to start a Boltzmann (2.3) fit.

    The Boltzmann backup is no contraction and its likelihood is rough: from the MLE
    start, L-BFGS can stall in a poor optimum that distorts even the observed dynamics.
    The LSE optimum is a start close to the Boltzmann one.
    """
    return IRLDProblem.create(problem.tile_map, problem.config.with_updates(backup="lse", uncertainty="none"))


class EDEstimator:
    """Tabular ED with exact implicit gradients."""

    name = "ed"

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Maximise eq. 2.10 + log prior over theta; the reward is the map's."""
        t0 = time.perf_counter()
        stats = SufficientStats.from_transitions(problem.tile_map, data)
        if warm_start is None and problem.config.backup == "boltzmann":
            warm_start = self.fit(lse_continuation(problem), data)
        warm = warm_start is not None and warm_start.theta.shape == (problem.tile_map.n_tile_types, 5, 5)
        explored_at = stats.n_transitions
        if warm:
            assert warm_start is not None
            starts = [warm_start.theta]
            Q0 = warm_start.Q if warm_start.Q.shape == (problem.tile_map.n_states, 5) else None
            last = float(warm_start.extra.get("explored_at_transitions", 0.0))
            if stats.n_transitions >= REEXPLORE_GROWTH * last:
                starts += alternative_starts(problem, stats, warm_start.theta)
            else:
                explored_at = last
        else:
            starts = cold_starts(problem, stats)
            Q0 = None
        H_prev = warm_start.extra.get("neg_hessian") if warm and warm_start is not None and warm_start.method == self.name else None
        runs = [self._maximize(problem, stats, theta0, Q0, H_prev) for theta0 in starts]
        start_values = [-float(res.fun) for _, res in runs]  # J at each start's optimum (L-BFGS minimised -J)
        objective, res = runs[int(np.argmax(start_values))]
        theta = res.x.reshape(starts[0].shape)
        final = objective(theta, need_grad=False)
        return assemble_estimate(
            self.name,
            problem,
            theta,
            grad_theta=lambda t: objective(t).grad_theta,
            terms=final.terms,
            reward=problem.R,
            iterations=int(res.nit),
            converged=bool(res.success),
            message=str(res.message),
            t0=t0,
            Q0=final.vi.Q,
            extra={
                "evaluations": sum(o.evaluations for o, _ in runs),
                "backups": sum(o.backups for o, _ in runs),
                "krylov_iterations": sum(o.krylov_iterations for o, _ in runs),
                "start_values": start_values,
                "explored_at_transitions": explored_at,
            },
            neg_hessian=objective.neg_hessian,
        )

    @staticmethod
    def _maximize(
        problem: IRLDProblem, stats: SufficientStats, theta0: np.ndarray, Q0: np.ndarray | None, H_prev: np.ndarray | None
    ) -> tuple[EDObjective, OptimizeResult]:
        """L-BFGS on J from ``theta0``; returns the objective (with its warm-start state) and the result."""
        objective = EDObjective(problem, stats, Q0=Q0)
        shape = theta0.shape

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            out = objective(x.reshape(shape))
            return out.value, out.grad_theta.reshape(-1)

        scale: np.ndarray | None = None
        if H_prev is not None and np.shape(H_prev) == (theta0.size, theta0.size):
            scale = hessian_preconditioner(np.asarray(H_prev))  # the last fit's curvature: a few steps
        if scale is None:
            scale = stats_preconditioner(stats, theta0, problem.prior.strength)
        return objective, lbfgs_maximize(fun, theta0.reshape(-1), max_iter=problem.config.max_iter, scale=scale)


REEXPLORE_GROWTH = 2.0
"""A warm-started fit tries the alternative start again once the data have grown by this
factor since the last fit that tried it (so O(log N) of the updates pay for it)."""


BLOCKED_STAY_PROB = 0.96
"""The "blocked" start puts this probability on staying for every action (0.01 on each move)."""


def alternative_starts(problem: IRLDProblem, stats: SufficientStats, theta: np.ndarray) -> list[np.ndarray]:
    """``theta`` with the unobserved tile types set to each of two hypotheses that the
    prior-mean start does not cover: "random" (uniform outcomes) and "blocked" (every
    action stays).  None if multi_start is off or every tile type is observed; a
    hypothesis ``theta`` already holds is skipped."""
    unobserved = ~np.asarray(stats.observed, dtype=bool)
    if not problem.config.multi_start or not unobserved.any():
        return []
    blocked = np.full(N_OUTCOMES, (1.0 - BLOCKED_STAY_PROB) / (N_OUTCOMES - 1))
    blocked[STAY] = BLOCKED_STAY_PROB
    starts = []
    for logits in (np.zeros(N_OUTCOMES), np.log(blocked)):
        alternative = np.array(theta, dtype=np.float64, copy=True)
        alternative[unobserved] = logits
        if not np.allclose(outcome_probs(alternative), outcome_probs(theta), atol=1e-3):
            starts.append(alternative)
    return starts


def cold_starts(problem: IRLDProblem, stats: SufficientStats) -> list[np.ndarray]:
    """Initial logits of a fit without a warm start.

    The first is the MLE estimate (the thesis's Algorithm 1: theta <- MLE), which puts
    every unobserved tile type at the prior mean.  J is not concave: from the nominal
    prior mean ("a pit is walked through like land") L-BFGS can stop in an optimum
    where the person's avoidance is only half explained, several nats of J below the
    one reached from uniform outcomes (``test_ed_multi_start_escapes_an_optimum_the_prior_start_stalls_in``
    holds such a case).  With
    ``multi_start`` the unobserved tile types also start as "random" and as "blocked"
    (:func:`alternative_starts`); the fit keeps the highest J, so the choice among the
    hypotheses is the objective's, not the start's.
    """
    first = logits_from_probs(count_estimate(problem, stats))
    return [first, *alternative_starts(problem, stats, first)]
