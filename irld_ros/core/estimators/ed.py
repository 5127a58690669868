"""ED: Estimation of Dynamics with the reward known (thesis 2.2, eq. 2.8-2.14).

theta* = argmax_theta  sum log pi_theta(a|s) + sum log T_theta(s'|s,a) + log p(theta)

pi_theta is the Boltzmann policy of the soft Bellman fixed point under T_theta; the
exact gradient goes through that fixed point by one adjoint solve
(:mod:`irld_ros.core.implicit`).  Optimised with L-BFGS from the MLE estimate (as the
thesis's Algorithm 1 starts from theta <- MLE) or from a warm start; a warm start
that carries its Laplace Hessian (``extra["neg_hessian"]``) also whitens the L-BFGS
coordinates with it, so an online update after a few new transitions takes a handful
of iterations.

With ``estimate_beta`` and ``estimate_gamma`` the rationality and the discount are
parameters too: L-BFGS runs over ``(theta, u = log beta, g = logit gamma)`` with the exact
dJ/dbeta and dJ/dgamma of :mod:`.objective` and the priors of :mod:`.nuisance`; both are
identified by the behaviour on observed tiles, since the reward is known.  Their Laplace
covariance comes from the joint observed information (theta block, the cross columns and
the curvature in (u, g) by central differences of the exact gradient), and the dynamics'
uncertainty is then the marginal one (the Schur complement), so an uncertain beta or
gamma widens the intervals of everything it trades off against.  A discount held at the
wrong value is a misspecified model: fitted at gamma 0.9, a person planning at 0.95 shows
avoidance the model can only explain by false dynamics (see docs/model.md).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import OptimizeResult

from ..demos import Transitions
from ..dynamics import logits_from_probs, outcome_probs
from ..gridworld import N_OUTCOMES, STAY
from .base import Estimate, IRLDProblem, SufficientStats
from .fitting import PRECONDITIONER_FLOOR, assemble_estimate, hessian_preconditioner, lbfgs_maximize, stats_preconditioner
from .laplace import adjoint_neg_hessian, lagged_neg_hessian
from .latent import LatentStats, expected_counts, expected_told_apart, make_objective, sufficient_stats, told_apart_counts
from .mle import count_estimate
from .nuisance import BETA_PRIOR_LOG_STD, GAMMA_PRIOR_LOGIT_STD, Nuisance, logit, marginal_information
from .objective import PROBE_ADJOINT_RTOL, PROBE_MAX_BACKUPS, PROBE_VI_TOL, EDObjective
from .pooling import pooling_floor, pooling_log_prior_per_type
from .uncertainty import AMBIGUITY_NATS, ambiguity_gap, ambiguous_pairs, count_floor


def lse_continuation(problem: IRLDProblem) -> IRLDProblem:
    """The same problem with the log-sum-exp backup (2.4), to start a Boltzmann (2.3) fit.

    The Boltzmann backup is no contraction and its likelihood is rough: from the MLE
    start, L-BFGS can stall in a poor optimum that distorts even the observed dynamics.
    The LSE optimum is a start close to the Boltzmann one.
    """
    return IRLDProblem.create(problem.tile_map, problem.config.with_updates(backup="lse", uncertainty="none"))


class EDEstimator:
    """Tabular ED with exact implicit gradients; ``check_held_gamma``: where gamma is held
    (every action latent), withhold the claims that rest on it (:func:`held_gamma_sensitive`)."""

    name = "ed"

    def __init__(self, check_held_gamma: bool = True) -> None:
        self.check_held_gamma = check_held_gamma

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Maximise eq. 2.10 + log prior over theta (and log beta, logit gamma); the reward is the map's."""
        t0 = time.perf_counter()
        stats = sufficient_stats(problem.tile_map, data)  # unobserved actions marginalised (:mod:`.latent`)
        if all_actions_latent(stats):
            problem = problem.with_transitions_inferred()
        nuisance = Nuisance.of(problem.config)
        joint = nuisance.size > 0
        if warm_start is None and problem.config.backup == "boltzmann":
            warm_start = self.fit(lse_continuation(problem), data)
        warm = warm_start is not None and warm_start.theta.shape == (problem.tile_map.n_tile_types, 5, 5)
        explored_at = stats.n_transitions
        if warm:
            assert warm_start is not None
            starts = [warm_start.theta]
            Q0 = warm_start.Q if warm_start.Q.shape == (problem.tile_map.n_states, 5) else None
            Q0_beta = warm_start.beta if np.isfinite(warm_start.beta) and warm_start.beta > 0 else None
            V0 = warm_start.V if Q0 is not None else None  # Q0's soft value at Q0_beta
            nu0 = warm_start.extra.get("adjoint_nu")
            last = float(warm_start.extra.get("explored_at_transitions", 0.0))
            if stats.n_transitions >= REEXPLORE_GROWTH * last:
                starts += alternative_starts(problem, stats, warm_start.theta)
            else:
                explored_at = last
        else:
            starts = cold_starts(problem, stats)
            Q0 = Q0_beta = V0 = nu0 = None
        earlier = warm_start.extra if warm and warm_start is not None and warm_start.method == self.name else None
        H_prev = earlier.get("neg_hessian") if earlier is not None else None
        coupling = beta_coupling(earlier) if nuisance.u0 is not None else None
        tail0 = nuisance.start(warm_start if warm else None) if joint else None
        runs = [
            self._maximize(problem, stats, theta0, (Q0, Q0_beta, V0), H_prev, tail0, tail_coupling(earlier), nu0=nu0 if i == 0 else None)
            for i, theta0 in enumerate(starts)
        ]
        n = starts[0].size
        spent = list(runs)  # every run whose work the estimate reports
        if nuisance.u0 is not None and not warm and tail0 is not None:
            restart, fixed = fixed_beta_restart(problem, stats, starts, runs, tail0)
            runs += restart
            spent += restart + fixed
        start_values = [-float(res.fun) for _, res in runs]  # J at each start's optimum (L-BFGS minimised -J)
        best = int(np.argmax(start_values))
        objective, res = runs[best]
        theta = res.x[:n].reshape(starts[0].shape)
        fitted = problem
        laplace_info: dict[str, object] = {}

        def lagged(
            t: np.ndarray, log_beta_curvature: float | None = None
        ) -> np.ndarray:  # an online update reuses H_pi for a while (laplace.py)
            H, info = lagged_neg_hessian(objective, t, earlier, log_beta_curvature=log_beta_curvature)
            laplace_info.update(info)
            return H

        neg_hessian: Callable[[np.ndarray], np.ndarray] = lagged
        tail_cov = np.full((nuisance.size, nuisance.size), np.nan)
        if joint:
            tail = res.x[n:]
            beta_hat, gamma_hat = nuisance.values(tail)
            objective.beta = problem.config.beta if beta_hat is None else beta_hat
            objective.gamma = problem.config.gamma if gamma_hat is None else gamma_hat
            fitted = IRLDProblem.create(problem.tile_map, problem.config.with_updates(beta=objective.beta, gamma=objective.gamma))

            def joint_neg_hessian(t: np.ndarray) -> np.ndarray:
                nonlocal tail_cov
                H_tt = lagged(t, 1.0 / BETA_PRIOR_LOG_STD**2 if nuisance.u0 is not None else None)
                # the beta coupling is action-likelihood information too: lagged with H_pi, or
                # computed with it (laplace.policy_hessian's u column) when it is refreshed
                lag = laplace_info.get("laplace_refreshed") is False and coupling is not None and coupling[0].shape == (t.size,)
                fresh = beta_coupling(laplace_info) if laplace_info.get("laplace_refreshed") else None
                # the gamma column lags with H_pi as well (the action likelihood's, by central differences)
                held = tail_coupling(earlier) if laplace_info.get("laplace_refreshed") is False else None
                if held is not None and held[0].shape == (t.size, nuisance.size):
                    (C, N), (H, tail_cov) = held, marginal_information(H_tt, *held, informed=problem.prior.strength)
                else:
                    H, tail_cov, (C, N) = marginal_neg_hessian(objective, t, nuisance, tail, H_tt, coupling if lag else fresh)
                laplace_info.update(tail_coupling=C, tail_curvature=N)
                if nuisance.beta_index is not None:
                    laplace_info.update(beta_coupling=C[:, 0].copy(), beta_curvature=float(N[0, 0]))
                return H

            neg_hessian = joint_neg_hessian

        value_at_fit = lambda t: objective(t, need_grad=False, update_warm_start=False).value  # noqa: E731
        relabel = all_actions_latent(stats)
        if relabel:
            theta = canonical_labelling(problem, value_at_fit, theta)
        theta, kept_prior = keep_prior_where_uninformed(
            value_at_fit,
            theta,
            logits_from_probs(problem.prior.mean),
            ~np.asarray(stats.observed, dtype=bool),
        )
        alternatives = [
            outcome_probs(
                canonical_labelling(problem, value_at_fit, r.x[:n].reshape(theta.shape)) if relabel else r.x[:n].reshape(theta.shape)
            )
            for i, (_, r) in enumerate(runs)
            if i != best and start_values[i] >= start_values[best] - AMBIGUITY_NATS
        ]
        # a warm fit that did not try the other starts (the data have not grown enough) keeps the last finding
        carried = earlier.get("ambiguous_pairs") if earlier is not None and len(runs) == 1 and explored_at < stats.n_transitions else None
        ambiguous = ambiguity(problem, outcome_probs(theta), alternatives, carried)
        final = objective(theta, need_grad=False)
        estimate = assemble_estimate(
            self.name,
            fitted,
            theta,
            grad_theta=lambda t: objective(t).grad_theta,
            terms=final.terms,
            reward=problem.R,
            iterations=int(res.nit),
            converged=bool(res.success),
            message=str(res.message),
            t0=t0,
            vi=final.vi,
            extra={
                "evaluations": sum(o.evaluations for o, _ in spent),
                "backups": sum(o.backups for o, _ in spent),
                "krylov_iterations": sum(o.krylov_iterations for o, _ in spent),
                "start_values": start_values,
                "explored_at_transitions": explored_at,
                "prior_kept": [problem.tile_map.tile_names[k] for k in kept_prior],
                "ambiguous_pairs": None if ambiguous is None else ambiguous.tolist(),
                "ambiguity_gap": ambiguity_gap(outcome_probs(theta), alternatives, problem.config.identifiable_outcomes).tolist()
                if alternatives
                else None,
            },
            ambiguous=ambiguous,
            neg_hessian=neg_hessian,
        )
        estimate.extra.update(laplace_info)
        # delta method: std(beta) = beta std(log beta), std(gamma) = gamma (1 - gamma) std(logit gamma)
        if nuisance.beta_index is not None and np.isfinite(tail_cov[nuisance.beta_index, nuisance.beta_index]):
            estimate.beta_std = estimate.beta * float(np.sqrt(max(tail_cov[nuisance.beta_index, nuisance.beta_index], 0.0)))
        if nuisance.gamma_index is not None and np.isfinite(tail_cov[nuisance.gamma_index, nuisance.gamma_index]):
            g = estimate.gamma
            estimate.gamma_std = g * (1.0 - g) * float(np.sqrt(max(tail_cov[nuisance.gamma_index, nuisance.gamma_index], 0.0)))
        flags = np.asarray(estimate.action_identifiable, dtype=bool)
        observed = direct_counts(problem, stats)
        tail_at_fit = res.x[n:] if joint else None
        profile = (lambda t, held: profiled_value(objective, t, held, nuisance, tail_at_fit)) if problem.transitions_inferred else None
        boundary = boundary_ambiguity(problem, value_at_fit, theta, flags, observed, profile=profile, best=final.value)
        if relabel:
            data_at_fit = lambda t: data_terms(objective(t, need_grad=False, update_warm_start=False).terms)  # noqa: E731
            boundary |= moving_stay_swapped(theta, flags, data_at_fit, problem.config.identifiable_std)
            if self.check_held_gamma:
                sensitive = held_gamma_sensitive(problem, data, estimate, flags)
                estimate.extra["held_gamma_withheld"] = sensitive.tolist()
                boundary |= sensitive
        # no claim on a taken pair tighter than its own transitions (actions inferred: their expected counts)
        latent = stats if isinstance(stats, LatentStats) and stats.latent_count.size else None
        if latent is not None:
            probs = outcome_probs(theta)
            counts = expected_counts(problem, latent, probs, estimate.pi)
            told = expected_told_apart(problem, latent, probs, estimate.pi)
        else:
            counts, told = observed, told_apart_counts(problem, stats)
        floor = count_floor(estimate.probs, estimate.prob_std, counts, problem.config.identifiable_outcomes, told)
        c = problem.config  # an untaken move's claim is the data's, not the pooling prior's
        pooled = pooling_floor(
            estimate.extra.get("neg_hessian"),
            estimate.probs,
            estimate.prob_std,
            counts,
            c.pooling_strength,
            problem.prior,
            c.identifiable_outcomes,
        )
        floor = np.maximum(floor, pooled)
        if boundary.any() or latent is not None or (floor > 1.0).any():
            estimate = estimate.widened(problem, factor=floor, withheld=boundary)
        estimate.extra["boundary_withheld"] = boundary.tolist()
        estimate.extra["adjoint_nu"] = objective.nu  # where the next warm fit's adjoint solves start
        return estimate

    @staticmethod
    def _maximize(
        problem: IRLDProblem,
        stats: SufficientStats,
        theta0: np.ndarray,
        warm: tuple[np.ndarray | None, float | None, np.ndarray | None],
        H_prev: np.ndarray | None,
        tail0: np.ndarray | None = None,
        coupling: tuple[np.ndarray, np.ndarray] | None = None,
        *,
        nu0: np.ndarray | None = None,
    ) -> tuple[EDObjective, OptimizeResult]:
        """L-BFGS on J from ``theta0`` (and the free ones of ``u = log beta``, ``g = logit gamma``
        from ``tail0`` if given, :mod:`.nuisance`: the result's ``x`` is then ``theta`` flat
        followed by them; None holds both at the configured values); returns the objective (with its
        warm-start state) and the result.  ``warm``: ``(Q0, beta, V0)``, the Q* a warm fit's solves
        start from, the beta it was solved at and its soft value if known (``(None, None, None)``: cold).  ``H_prev`` (the last fit's information of theta,
        marginal over the tail) and ``coupling`` (its ``(C, N)``, :func:`marginal_neg_hessian`)
        precondition a warm fit with the last fit's joint curvature; ``nu0`` (S,), the last fit's
        adjoint, starts its adjoint solves."""
        objective = make_objective(problem, stats, Q0=warm[0], Q0_beta=warm[1], V0=warm[2])
        if nu0 is not None and np.shape(nu0) == (problem.tile_map.n_states,):
            objective.nu = nu0
        shape = theta0.shape
        n = theta0.size
        nuisance = Nuisance.of(problem.config)

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            if tail0 is None:
                out = objective(x.reshape(shape))
                return out.value, out.grad_theta.reshape(-1)
            beta, gamma = nuisance.values(x[n:])
            out = objective(x[:n].reshape(shape), beta=beta, gamma=gamma)
            prior, prior_grad = nuisance.log_prior(x[n:])
            return out.value + prior, np.concatenate([out.grad_theta.reshape(-1), nuisance.tail_gradient(out, beta, gamma) + prior_grad])

        scale: np.ndarray | None = None
        if H_prev is not None and np.shape(H_prev) == (n, n):
            scale = hessian_preconditioner(np.asarray(H_prev))  # the last fit's curvature: a few steps
        if scale is None:
            scale = stats_preconditioner(stats, theta0, problem.prior.strength)
        x0: np.ndarray = theta0.reshape(-1)
        if tail0 is not None:
            d_tail = nuisance.preconditioner(stats.n_transitions, PRECONDITIONER_FLOOR)
            m = d_tail.size
            joint = None
            if coupling is not None and H_prev is not None and np.shape(H_prev) == (n, n) and np.shape(coupling[0]) == (n, m):
                C, N = np.asarray(coupling[0]), np.asarray(coupling[1])
                if np.all(np.isfinite(N)) and np.linalg.eigvalsh(N)[0] > 0:
                    J = np.zeros((n + m, n + m))
                    J[:n, :n] = np.asarray(H_prev) + C @ np.linalg.solve(N, C.T)  # undo the Schur complement
                    J[:n, n:], J[n:, :n], J[n:, n:] = C, C.T, N
                    joint = hessian_preconditioner(J)
            if joint is not None:
                scale = joint
            elif np.ndim(scale) == 2:
                L = np.zeros((n + m, n + m))
                L[:n, :n] = scale
                L[n:, n:] = np.diag(d_tail)
                scale = L
            else:
                scale = np.append(scale, d_tail)
            x0 = np.append(x0, tail0)
        return objective, lbfgs_maximize(fun, x0, max_iter=problem.config.max_iter, scale=scale)


def beta_coupling(extra: dict | None) -> tuple[np.ndarray, float] | None:
    """``(h, h_uu)`` of an earlier estimate's joint information (:func:`marginal_neg_hessian`,
    kept in its ``extra``), or None if it has none."""
    h, h_uu = (extra or {}).get("beta_coupling"), (extra or {}).get("beta_curvature")
    return (h, h_uu) if isinstance(h, np.ndarray) and isinstance(h_uu, float) else None


def tail_coupling(extra: dict | None) -> tuple[np.ndarray, np.ndarray] | None:
    """``(C, N)`` of an earlier estimate's joint information with the tail (:func:`marginal_neg_hessian`,
    kept in its ``extra``), or None if it has none."""
    C, N = (extra or {}).get("tail_coupling"), (extra or {}).get("tail_curvature")
    return (C, N) if isinstance(C, np.ndarray) and isinstance(N, np.ndarray) and C.ndim == 2 and N.shape == (C.shape[1],) * 2 else None


def marginal_neg_hessian(
    objective: EDObjective,
    theta: np.ndarray,
    nuisance: Nuisance,
    tail: np.ndarray,
    H_tt: np.ndarray | None = None,
    coupling: tuple[np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The observed information of theta with the free ones of (u, g) integrated out, their
    covariance, and the joint information's tail columns ``(C, N)``.

    With the joint information ``[[H_tt, C], [C^T, N]]`` (``H_tt`` from
    :func:`~.laplace.adjoint_neg_hessian` at the objective's beta and gamma, the columns
    ``C`` and ``N`` by central differences of the exact gradient in each of (u, g) at
    ``tail``, the priors included; ``H_tt`` and u's column ``coupling = (h, h_uu)`` given,
    e.g. the lagged ones of a warm update, are used as they are), the marginal information
    of theta and the tail's covariance are :func:`~.nuisance.marginal_information`'s.
    """
    H_tt = adjoint_neg_hessian(objective, theta) if H_tt is None else H_tt
    n, m = theta.size, nuisance.size
    C: np.ndarray = np.zeros((n, m))
    N: np.ndarray = np.zeros((m, m))
    known = np.zeros(m, dtype=bool)
    if coupling is not None and nuisance.beta_index is not None:
        C[:, 0], N[0, 0], known[0] = np.asarray(coupling[0]), float(coupling[1]), True

    def grad(v: np.ndarray) -> np.ndarray:
        beta, gamma = nuisance.values(v)
        out = objective(
            theta,
            beta=beta,
            gamma=gamma,
            update_warm_start=False,
            vi_tol=PROBE_VI_TOL,
            adjoint_rtol=PROBE_ADJOINT_RTOL,
            vi_max_iter=PROBE_MAX_BACKUPS,
        )
        return np.concatenate([out.grad_theta.reshape(-1), nuisance.tail_gradient(out, beta, gamma) + nuisance.log_prior(v)[1]])

    steps = nuisance.steps()
    for j in np.flatnonzero(~known):
        e = np.zeros(m)
        e[j] = steps[j]
        column = -(grad(tail + e) - grad(tail - e)) / (2 * steps[j])
        C[:, j], N[:, j] = column[:n], column[n:]
    N[np.ix_(~known, known)] = N[np.ix_(known, ~known)].T  # u's given column has no cross terms
    N = 0.5 * (N + N.T)
    marginal, cov = marginal_information(H_tt, C, N, informed=objective.problem.prior.strength)
    return marginal, cov, (C, N)


LOW_BETA_RESTART = 2.0
"""A cold joint fit whose beta ends below the configured beta / this also tries
:func:`fixed_beta_restart`."""


def ambiguity(problem: IRLDProblem, best: np.ndarray, alternatives: list[np.ndarray], carried: list | None) -> np.ndarray | None:
    """The pairs no flag of the estimate with probabilities ``best`` may claim: those that
    the optima of other starts within AMBIGUITY_NATS (``alternatives``) put elsewhere
    (:func:`~.uncertainty.ambiguous_pairs`), or, where no other start ran, the last fit's
    finding ``carried`` (its ``extra["ambiguous_pairs"]``).  None where the std limit is
    off or there is nothing to go on."""
    c = problem.config
    if c.identifiable_std >= 1.0:
        return None
    if alternatives:
        return ambiguous_pairs(best, alternatives, c.identifiable_std, c.identifiable_outcomes)
    if carried is not None and np.shape(carried) == best.shape[:2]:
        return np.asarray(carried, dtype=bool)
    return None


def fixed_beta_restart(
    problem: IRLDProblem,
    stats: SufficientStats,
    starts: list[np.ndarray],
    runs: list[tuple[EDObjective, OptimizeResult]],
    tail0: np.ndarray,
) -> tuple[list[tuple[EDObjective, OptimizeResult]], list[tuple[EDObjective, OptimizeResult]]]:
    """One more joint run, from the best theta at the configured beta (and gamma), where every joint run
    ended at a low beta (below ``config.beta / LOW_BETA_RESTART``, u first in the tail ``tail0``); ([], []) otherwise.
    Returns that run (to compare with the others) and the fixed-beta runs it took.

    J is multimodal in (theta, beta) jointly: on little data every start can slide to a
    "nearly random person" optimum (beta < 1), where the avoidance that the trap dynamics
    would explain is put down to chance, nats of J below the optimum at a higher beta that
    the warm online path reaches.  The restart first fits theta from every start with beta
    held at ``config.beta``, then frees beta from the best of those; the fit keeps whichever
    run reaches the higher J, so a person who is nearly random keeps the low beta.
    """
    n = starts[0].size
    if max(float(res.x[n]) for _, res in runs) >= float(tail0[0]) - float(np.log(LOW_BETA_RESTART)):
        return [], []
    fixed = [EDEstimator._maximize(problem, stats, theta0, (None, None, None), None) for theta0 in starts]
    _, best = max(fixed, key=lambda run: -float(run[1].fun))
    return [EDEstimator._maximize(problem, stats, best.x.reshape(starts[0].shape), (None, None, None), None, tail0)], fixed


UNINFORMED_RTOL = 1e-9
""":func:`keep_prior_where_uninformed` keeps the prior's logits of a tile type if J drops by no
more than this, relative to ``max(1, |J|)`` (the solves' own noise is about 1e-12)."""


def keep_prior_where_uninformed(
    value: Callable[[np.ndarray], float], theta: np.ndarray, prior_logits: np.ndarray, unobserved: np.ndarray
) -> tuple[np.ndarray, list[int]]:
    """``theta`` with each unobserved tile type that the data do not inform set back to the
    prior mean, and the tile types so set.

    A tile type that no behaviour informs (unreachable, or far from every route) leaves J
    flat in its logits but for the prior's gentle curvature; L-BFGS stops on the whitened
    gradient there, so a run from an alternative start can stop well away from the prior
    mode and still win the comparison of starts by the noise of the other runs' stopping
    points (the unreachable map's pits).  For each
    unobserved tile type k whose logits differ from the prior's, ``theta[k]`` takes the
    prior's (the MAP of J where the data are silent) if ``value`` (J at fixed beta) drops
    by no more than :data:`UNINFORMED_RTOL`: the data cannot tell, so the estimate stays at
    the prior.  Where the person's behaviour does inform k (an avoided pit), going back
    costs nats of the action likelihood and k keeps its fit.
    """
    theta = np.array(theta, dtype=np.float64, copy=True)
    candidates = [
        k for k in np.flatnonzero(unobserved) if not np.allclose(outcome_probs(theta[k]), outcome_probs(prior_logits[k]), atol=1e-6)
    ]
    if not candidates:
        return theta, []
    best = value(theta)
    kept = []
    for k in candidates:
        trial = theta.copy()
        trial[k] = prior_logits[k]
        v = value(trial)
        if v >= best - UNINFORMED_RTOL * max(1.0, abs(best)):
            theta, best = trial, max(best, v)
            kept.append(int(k))
    return theta, kept


BOUNDARY_COUNT = 100.0
"""A flagged pair with at least this many transitions of its own is not probed by
:func:`boundary_ambiguity`: its counts alone bound every outcome's std by ``0.5 / sqrt(101)``."""
BOUNDARY_MARGIN = 0.01
""":func:`boundary_ambiguity` probes this much beyond ``2 * identifiable_std`` in TV."""


def probe_reach(identifiable_std: float) -> float:
    """How far in TV a claim's checks move or compare it: ``2 * identifiable_std`` +
    :data:`BOUNDARY_MARGIN` (:func:`boundary_ambiguity`, :func:`moving_stay_swapped`,
    :func:`held_gamma_sensitive`)."""
    return 2.0 * identifiable_std + BOUNDARY_MARGIN


def direct_counts(problem: IRLDProblem, stats: SufficientStats) -> np.ndarray:
    """(K, A) weighted number of transitions with the action observed per (tile type, action)."""
    K = problem.tile_map.n_tile_types
    counts = np.zeros((K, N_OUTCOMES))
    np.add.at(counts, (stats.group_k, stats.group_a), stats.group_count)
    return counts


def boundary_ambiguity(
    problem: IRLDProblem,
    value: Callable[[np.ndarray], float],
    theta: np.ndarray,
    flags: np.ndarray,
    counts: np.ndarray,
    *,
    profile: Callable[[np.ndarray, np.ndarray], float] | None = None,
    best: float | None = None,
) -> np.ndarray:
    """(K, A) bool: flagged pairs whose probabilities can move by more than ``2 *
    identifiable_std`` in TV at a cost of at most :data:`~.uncertainty.AMBIGUITY_NATS` of J
    (``value``, at the fit's beta; ``best`` its value at ``theta`` if known) -- a
    likelihood-ratio check where the Laplace step is blind.

    The Laplace std comes from the softmax Jacobian, which vanishes as a probability
    saturates: a pair the data barely touch, estimated at 0 or 1 (an avoided type estimated
    stuck, an action never pressed), reads a small std however weakly J pins it.  For each
    flagged pair with fewer than :data:`BOUNDARY_COUNT` transitions of its own, its row
    ``p[k, a]`` is moved toward each of three hypotheses (the prior mean, "stays", uniform
    outcomes) just past ``2 * identifiable_std`` in TV, the rest held; where J drops by no
    more than AMBIGUITY_NATS the data do not exclude it and the pair is not claimed.  A tile
    type's rows are then probed together too (:func:`moved_rows`: each row toward the
    hypothesis, by the same TV or all the way; the flagged rows it moves that far are the
    ones not claimed where J allows it): one row moved alone can be excluded by the
    others' explanation of the data (pose-only moves out of mud explained by a "stay" action
    that moves, every move action staying), which the whole type moved to the hypothesis
    no longer holds.  Holding the rest fixed (no re-optimisation) can only find less
    ambiguity than the profile likelihood would, never more; with ``profile`` (J with the
    given rows held and every other row and beta re-fitted, :func:`profiled_value`; given
    where the transitions are inferred, ``IRLDProblem.transitions_inferred``) the moved row,
    and the moved tile type, that J at the rest held excludes least of the three is tried
    once more at the profile where a row is saturated (:data:`PROFILE_SATURATED`)."""
    c = problem.config
    out = np.zeros(flags.shape, dtype=bool)
    if c.identifiable_std >= 1.0 or not flags.any():
        return out
    probs = outcome_probs(theta)
    stays = np.zeros(N_OUTCOMES)
    stays[STAY] = 1.0
    targets = [problem.prior.mean, np.broadcast_to(stays, probs.shape), np.full(probs.shape, 1.0 / N_OUTCOMES)]
    best = value(theta) if best is None else best
    reach = probe_reach(c.identifiable_std)
    for k, a in zip(*np.nonzero(flags & (counts < BOUNDARY_COUNT))):
        nearest: tuple[float, np.ndarray] | None = None  # the trial J excludes least
        for target in targets:
            tv = 0.5 * float(np.abs(target[k, a] - probs[k, a]).sum())
            if tv <= reach:
                continue
            trial = np.array(theta, dtype=np.float64, copy=True)
            trial[k, a] = np.log(np.maximum(moved_rows(probs[k, a][None], target[k, a][None], reach)[0], 1e-300))
            held = value(trial)
            if held >= best - AMBIGUITY_NATS:
                out[k, a] = True
                break
            nearest = (held, trial) if nearest is None or held > nearest[0] else nearest
        if not out[k, a] and nearest is not None and profile is not None and probs[k, a].max() >= PROFILE_SATURATED:
            held_row = np.zeros(flags.shape, dtype=bool)
            held_row[k, a] = True
            out[k, a] = profile(nearest[1], held_row) >= best - AMBIGUITY_NATS
    probed = flags & (counts < BOUNDARY_COUNT) & ~out
    for k in np.flatnonzero(probed.any(axis=1)):
        nearest_type: tuple[float, np.ndarray, np.ndarray] | None = None
        for target in targets:
            far = probed[k] & (0.5 * np.abs(target[k] - probs[k]).sum(axis=1) > reach)
            if not far.any():
                continue
            trial = np.array(theta, dtype=np.float64, copy=True)
            trial[k] = np.log(np.maximum(moved_rows(probs[k], target[k], reach), 1e-300))
            held = value(trial)
            if held >= best - AMBIGUITY_NATS:
                out[k] |= far
            elif nearest_type is None or held > nearest_type[0]:
                nearest_type = (held, trial, far)
        saturated = probs[k].max(axis=1) >= PROFILE_SATURATED
        if nearest_type is not None and profile is not None and (nearest_type[2] & saturated & ~out[k]).any():
            held_type = np.zeros(flags.shape, dtype=bool)
            held_type[k] = True
            if profile(nearest_type[1], held_type) >= best - AMBIGUITY_NATS:
                out[k] |= nearest_type[2]
    return out


HELD_GAMMA_LOGIT_SHIFT = GAMMA_PRIOR_LOGIT_STD
""":func:`held_gamma_sensitive` refits at the held gamma moved this far either way in logit
gamma: the one-sigma horizons of the prior a free gamma has (0.77 and 0.96 around 0.9)."""


def held_gamma_sensitive(problem: IRLDProblem, data: Transitions, estimate: Estimate, flags: np.ndarray) -> np.ndarray:
    """(K, A) bool: the flagged pairs whose outcome probabilities move by more than the
    probes' reach (:func:`probe_reach` in TV) when the fit is
    rerun, warm from ``estimate`` and without uncertainty, at gamma
    ``logit^-1(logit gamma -+ HELD_GAMMA_LOGIT_SHIFT)``.

    Where every action is latent the fit holds gamma (docs/model.md, "Discount: gamma
    estimated"): the data cannot tell the horizon, so a claim that another plausible horizon
    overturns is the held gamma's, not the data's.  Every false claim of the calibration's
    latent-action classes was a person planning at 0.8 or 0.95 against the held 0.9, the
    fit's beta off by a factor of 2-4 with it; marginalising gamma in the Laplace step
    widened none of their stds by more than 0.004, the refit moved two of them (stairs of
    validation seed 3018 and test seed 5003 at 200 demonstrations) by 0.55 and 0.32."""
    c = problem.config
    out = np.zeros(flags.shape, dtype=bool)
    if not flags.any():
        return out
    g0 = logit(c.gamma)
    held = Nuisance(None, g0)  # gamma from logit gamma, clipped to GAMMA_RANGE as a free gamma is
    for shift in (-HELD_GAMMA_LOGIT_SHIFT, HELD_GAMMA_LOGIT_SHIFT):
        _, gamma = held.values(np.array([g0 + shift]))
        other = IRLDProblem.create(problem.tile_map, c.with_updates(gamma=gamma, estimate_gamma=False, uncertainty="none"))
        alt = EDEstimator(check_held_gamma=False).fit(other, data, warm_start=estimate)
        out |= 0.5 * np.abs(alt.probs - estimate.probs).sum(axis=2) > probe_reach(
            c.identifiable_std
        )  # TV (core.metrics imports the estimators)
    return out & flags


def data_terms(terms: dict[str, float]) -> float:
    """The data's part of J (eq. 2.10 without the prior): its transition and action terms."""
    return float(terms["transition"] + terms["action"])


def moving_stay_swapped(theta: np.ndarray, flags: np.ndarray, data_value: Callable[[np.ndarray], float], std_limit: float) -> np.ndarray:
    """(K, A) bool: where every action is latent, the flagged "stay" rows estimated to move
    (by more than ``2 * std_limit`` in TV from staying) and the action whose outcome they
    take, where the swap explains the data within :data:`~.uncertainty.AMBIGUITY_NATS`
    (``data_value``: :func:`data_terms` of J): that action's row given the moving "stay"
    row's probabilities, and "stay" staying (:data:`BLOCKED_STAY_PROB`).

    With the actions hidden, a "stay" that moves left half the time is a "left" that fails
    half the time, pressed instead; the fit can end at either labelling while the action it
    displaced is barely used.  The comparison leaves the prior out: the pooling prior on the
    logits scores a staying row beside rows of near-zero moves as 150 nats less likely, a
    convention of its parametrisation, not evidence (:func:`canonical_labelling` uses the
    prior only to name a labelling the data cannot tell)."""
    out = np.zeros(flags.shape, dtype=bool)
    probs = outcome_probs(theta)
    staying = np.full(N_OUTCOMES, (1.0 - BLOCKED_STAY_PROB) / (N_OUTCOMES - 1))
    staying[STAY] = BLOCKED_STAY_PROB
    moving = flags[:, STAY] & (1.0 - probs[:, STAY, STAY] > probe_reach(std_limit))
    if not moving.any():
        return out
    at_fit = data_value(theta)
    for k in np.flatnonzero(moving):
        taken = int(np.argmax(probs[k, STAY, :STAY]))
        trial = np.array(theta, dtype=np.float64, copy=True)
        trial[k, taken] = theta[k, STAY]
        trial[k, STAY] = np.log(staying)
        if data_value(trial) >= at_fit - AMBIGUITY_NATS:
            out[k, [STAY, taken]] = True
    return out & flags


PROFILE_SATURATED = 0.95
""":func:`boundary_ambiguity` profiles only a row with an outcome at least this likely: where
the softmax saturates and the Laplace std is blind (a profile costs up to
:data:`PROFILE_MAX_ITER` evaluations of J; profiling every probed row made the pose-only fit at
64^2 four times slower)."""
PROFILE_MAX_ITER = 20
""":func:`profiled_value` runs at most this many L-BFGS iterations (from the held estimate, J only rises)."""


def profiled_value(
    objective: EDObjective, theta: np.ndarray, held: np.ndarray, nuisance: Nuisance | None = None, tail: np.ndarray | None = None
) -> float:
    """The profile likelihood of the ``held`` (K, A) outcome rows of ``theta``: J maximised
    over every other row and, with ``nuisance`` and ``tail`` (the fit's free ones of log beta,
    logit gamma), over them too (their prior counted), on the scale of J at the fit's
    beta (the tail prior at ``tail`` subtracted).  A held row's data can be explained
    otherwise: by another row of its tile type where actions are latent (the stays of a
    failing move taken by a "stay" action that moves), by other tile types' rows and beta
    (seed 5007 pose-only at 5 episodes: mud never entered, claimed stuck; its true rows, the
    rest held, 3.3 nats below the fit, the rest re-fitted 1.7).  At most
    :data:`PROFILE_MAX_ITER` L-BFGS iterations from the held estimate: J only rises, so a
    cut-off profile can find less ambiguity than the full one, never more."""
    from scipy.optimize import minimize

    free = ~np.asarray(held, dtype=bool)
    base = np.array(theta, dtype=np.float64, copy=True)
    if nuisance is None or tail is None or nuisance.size == 0:
        nuisance, tail = None, None
    tail0 = np.zeros(0) if tail is None else np.asarray(tail, dtype=np.float64)
    m = tail0.size

    def negative(x: np.ndarray) -> tuple[float, np.ndarray]:
        trial = base.copy()
        trial[free] = x[: x.size - m].reshape(-1, base.shape[2])
        if nuisance is None:
            out = objective(trial, update_warm_start=False)
            return -float(out.value), -np.asarray(out.grad_theta)[free].ravel()
        beta, gamma = nuisance.values(x[-m:])
        out = objective(trial, beta=beta, gamma=gamma, update_warm_start=False)
        prior, prior_grad = nuisance.log_prior(x[-m:])
        grad = np.concatenate([np.asarray(out.grad_theta)[free].ravel(), nuisance.tail_gradient(out, beta, gamma) + prior_grad])
        return -(float(out.value) + prior), -grad

    x0 = np.append(base[free].ravel(), tail0)
    res = minimize(negative, x0, jac=True, method="L-BFGS-B", options={"maxiter": PROFILE_MAX_ITER})
    at_fit = 0.0 if nuisance is None else nuisance.log_prior(tail0)[0]
    return -float(res.fun) - at_fit


def moved_rows(rows: np.ndarray, target: np.ndarray, reach: float) -> np.ndarray:
    """(A, O): each outcome row of ``rows`` moved toward ``target``'s by ``reach`` in TV, or
    onto it where it is nearer (:func:`boundary_ambiguity`'s joint probe of a tile type)."""
    tv = 0.5 * np.abs(target - rows).sum(axis=1, keepdims=True)
    step = np.minimum(1.0, reach / np.maximum(tv, 1e-300))
    return np.asarray(rows + step * (target - rows))


REEXPLORE_GROWTH = 2.0
"""A warm-started fit tries the alternative start again once the data have grown by this
factor since the last fit that tried it (so O(log N) of the updates pay for it)."""


BLOCKED_STAY_PROB = 0.96
"""The "blocked" start puts this probability on staying for every action (0.01 on each move)."""


def alternative_starts(problem: IRLDProblem, stats: SufficientStats, theta: np.ndarray) -> list[np.ndarray]:
    """``theta`` with the tile types it may be wrong about set to each hypothesis that the
    prior-mean start does not cover: "random" (uniform outcomes) and "blocked" (every
    action stays) for the unobserved tile types, and, where actions are latent (pose-only
    transitions, :mod:`.latent`), "random" and "displaced" (:func:`displaced_logits`) for
    the tile types those transitions leave from too: with the actions hidden, J is
    symmetric under relabelling the actions of a tile type but for the policy, and L-BFGS
    from one start can stop at a labelling the data do not support (intended "down"
    estimated as "left").  None if multi_start is off or there is nothing to cover; a
    hypothesis ``theta`` already holds is skipped."""
    unobserved = ~np.asarray(stats.observed, dtype=bool)
    latent = latent_tile_types(problem, stats)
    if not problem.config.multi_start or not (unobserved.any() or latent.any()):
        return []
    blocked = np.full(N_OUTCOMES, (1.0 - BLOCKED_STAY_PROB) / (N_OUTCOMES - 1))
    blocked[STAY] = BLOCKED_STAY_PROB
    K = problem.tile_map.n_tile_types
    hypotheses: list[tuple[np.ndarray, np.ndarray]] = [(unobserved | latent, np.zeros((K, N_OUTCOMES, N_OUTCOMES)))]
    if unobserved.any():
        hypotheses.append((unobserved, np.broadcast_to(np.log(blocked), (K, N_OUTCOMES, N_OUTCOMES))))
    if latent.any():
        hypotheses.append((latent, displaced_logits(problem, stats)))
    starts = []
    for which, logits in hypotheses:
        alternative = np.array(theta, dtype=np.float64, copy=True)
        alternative[which] = logits[which]
        if not np.allclose(outcome_probs(alternative), outcome_probs(theta), atol=1e-3):
            starts.append(alternative)
    return starts


LABELLING_TOLERANCE_NATS = 1e-6
""":func:`canonical_labelling` keeps the fit's labelling where the prior's costs more J than this."""


def all_actions_latent(stats: SufficientStats) -> bool:
    """Every transition's action is unobserved (pose-only data, :mod:`.latent`)."""
    return isinstance(stats, LatentStats) and stats.latent_count.size > 0 and np.size(stats.group_count) == 0


def canonical_labelling(problem: IRLDProblem, value: Callable[[np.ndarray], float], theta: np.ndarray) -> np.ndarray:
    """``theta`` with the action labels of each tile type permuted to the labelling of
    highest prior (the Dirichlet's and the pooling's, :mod:`.pooling`), the one part of J
    that depends on it; J itself (``value``) confirms the change.

    With every action unobserved the likelihood is invariant under relabelling the actions
    of any one tile type: on its cells the policy and the outcome rows permute together, so
    ``sum_a pi(a|s) T(s'|s,a)`` and every value are unchanged.  Which label is "down" is then
    the prior's convention (actions do what they are named), not the data's, and L-BFGS does
    not hop between labellings: a pose-only fit can end at one where intended "down" goes
    left.  Relabelling picks the convention; the data's claims are unchanged by it."""
    K, A = theta.shape[:2]
    prior = problem.prior
    perms = np.array(list(itertools.permutations(range(A))))
    out = np.array(theta, dtype=np.float64, copy=True)
    for k in range(K):
        options = theta[k][perms]  # (P, A, O): type k under every relabelling
        logp = np.log(np.maximum(outcome_probs(options), 1e-300))
        score = prior.strength * np.einsum("ao,pao->p", prior.mean[k], logp)
        score = score + pooling_log_prior_per_type(options, problem.config.pooling_strength)
        out[k] = options[int(np.argmax(score))]
    if np.array_equal(out, theta) or value(out) < value(theta) - LABELLING_TOLERANCE_NATS:
        return np.asarray(theta)
    return out


def latent_tile_types(problem: IRLDProblem, stats: SufficientStats) -> np.ndarray:
    """(K,) bool: tile types that transitions of unobserved action leave from."""
    out = np.zeros(problem.tile_map.n_tile_types, dtype=bool)
    if isinstance(stats, LatentStats) and stats.latent_s.size:
        out[np.unique(problem.tile[stats.latent_s])] = True
    return out


def displaced_logits(problem: IRLDProblem, stats: SufficientStats) -> np.ndarray:
    """(K, 5, 5) the "displaced" start of a latent tile type: each action has its intended
    outcome with probability 1/2, the rest spread as the tile type's pose-only transitions
    were displaced (their outcome masks split evenly), so the labelling starts from the
    actions' own names and the rates from the data."""
    K = problem.tile_map.n_tile_types
    seen = np.full((K, N_OUTCOMES), 1e-3)
    if isinstance(stats, LatentStats) and stats.latent_s.size:
        mask = np.asarray(stats.latent_mask, dtype=np.float64)
        share = mask / np.maximum(mask.sum(axis=1, keepdims=True), 1.0)
        np.add.at(seen, problem.tile[stats.latent_s], stats.latent_count[:, None] * share)
    spread = seen / seen.sum(axis=1, keepdims=True)
    probs = 0.5 * np.eye(N_OUTCOMES)[None, :, :] + 0.5 * spread[:, None, :]
    return np.asarray(logits_from_probs(probs / probs.sum(axis=2, keepdims=True)))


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
