"""ED: Estimation of Dynamics with the reward known (thesis 2.2, eq. 2.8-2.14).

theta* = argmax_theta  sum log pi_theta(a|s) + sum log T_theta(s'|s,a) + log p(theta)

pi_theta is the Boltzmann policy of the soft Bellman fixed point under T_theta; the
exact gradient goes through that fixed point by one adjoint solve
(:mod:`irld_ros.core.implicit`).  Optimised with L-BFGS from the MLE estimate (as the
thesis's Algorithm 1 starts from theta <- MLE) or from a warm start; a warm start
that carries its Laplace Hessian (``extra["neg_hessian"]``) also whitens the L-BFGS
coordinates with it, so an online update after a few new transitions takes a handful
of iterations.

With ``estimate_beta`` the rationality is a parameter too: L-BFGS runs over
``(theta, u = log beta)`` with the exact dJ/dbeta of :mod:`.objective` and a log-normal
prior ``u ~ N(log config.beta, BETA_PRIOR_LOG_STD^2)``; beta is identified by the
behaviour on observed tiles, since the reward is known.  Its Laplace standard deviation
comes from the joint observed information (theta block, the cross column and the
curvature in u by central differences of the exact gradient), and the dynamics'
uncertainty is then the marginal one (the Schur complement), so an uncertain beta
widens the intervals of everything it trades off against.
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
from .objective import PROBE_ADJOINT_RTOL, PROBE_MAX_BACKUPS, PROBE_VI_TOL, EDObjective
from .pooling import pooling_log_prior_per_type
from .uncertainty import AMBIGUITY_NATS, ambiguity_gap, ambiguous_pairs, count_floor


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
        """Maximise eq. 2.10 + log prior over theta (and log beta); the reward is the map's."""
        t0 = time.perf_counter()
        joint = problem.config.estimate_beta
        stats = sufficient_stats(problem.tile_map, data)  # unobserved actions marginalised (:mod:`.latent`)
        if warm_start is None and problem.config.backup == "boltzmann":
            warm_start = self.fit(lse_continuation(problem), data)
        warm = warm_start is not None and warm_start.theta.shape == (problem.tile_map.n_tile_types, 5, 5)
        explored_at = stats.n_transitions
        if warm:
            assert warm_start is not None
            starts = [warm_start.theta]
            Q0 = warm_start.Q if warm_start.Q.shape == (problem.tile_map.n_states, 5) else None
            Q0_beta = warm_start.beta if np.isfinite(warm_start.beta) and warm_start.beta > 0 else None
            last = float(warm_start.extra.get("explored_at_transitions", 0.0))
            if stats.n_transitions >= REEXPLORE_GROWTH * last:
                starts += alternative_starts(problem, stats, warm_start.theta)
            else:
                explored_at = last
        else:
            starts = cold_starts(problem, stats)
            Q0 = Q0_beta = None
        earlier = warm_start.extra if warm and warm_start is not None and warm_start.method == self.name else None
        H_prev = earlier.get("neg_hessian") if earlier is not None else None
        coupling = beta_coupling(earlier)
        log_beta0 = None
        if joint:
            previous = warm_start.beta if warm and warm_start is not None else float("nan")
            log_beta0 = float(np.log(previous if np.isfinite(previous) and previous > 0 else problem.config.beta))
        runs = [self._maximize(problem, stats, theta0, (Q0, Q0_beta), H_prev, log_beta0, coupling if joint else None) for theta0 in starts]
        n = starts[0].size
        spent = list(runs)  # every run whose work the estimate reports
        if joint and not warm and log_beta0 is not None:
            restart, fixed = fixed_beta_restart(problem, stats, starts, runs, log_beta0)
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
        beta_info: dict[str, float] = {}
        if joint:
            beta_hat = float(np.exp(np.clip(res.x[n], -LOG_BETA_BOUND, LOG_BETA_BOUND)))
            objective.beta = beta_hat
            fitted = IRLDProblem.create(problem.tile_map, problem.config.with_updates(beta=beta_hat))

            def joint_neg_hessian(t: np.ndarray) -> np.ndarray:
                H_tt = lagged(t, 1.0 / BETA_PRIOR_LOG_STD**2)
                # the beta coupling is action-likelihood information too: lagged with H_pi, or
                # computed with it (laplace.policy_hessian's u column) when it is refreshed
                lag = laplace_info.get("laplace_refreshed") is False and coupling is not None and coupling[0].shape == (t.size,)
                fresh = beta_coupling(laplace_info) if laplace_info.get("laplace_refreshed") else None
                H, beta_info["log_beta_var"], (h, h_uu) = marginal_neg_hessian(
                    objective,
                    t,
                    beta_hat,
                    H_tt,
                    coupling if lag else fresh,
                )
                laplace_info.update(beta_coupling=h, beta_curvature=float(h_uu))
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
        if joint and np.isfinite(beta_info.get("log_beta_var", np.nan)):
            # delta method: std(beta) = beta * std(log beta)
            estimate.beta_std = estimate.beta * float(np.sqrt(max(beta_info["log_beta_var"], 0.0)))
        flags = np.asarray(estimate.action_identifiable, dtype=bool)
        observed = direct_counts(problem, stats)
        profile = (lambda t, k, a: profiled_value(objective, t, k, a)) if relabel else None
        boundary = boundary_ambiguity(problem, value_at_fit, theta, flags, observed, profile=profile)
        if relabel:
            data_at_fit = lambda t: data_terms(objective(t, need_grad=False, update_warm_start=False).terms)  # noqa: E731
            boundary |= moving_stay_swapped(theta, flags, data_at_fit, problem.config.identifiable_std)
        # no claim on a taken pair tighter than its own transitions (actions inferred: their expected counts)
        latent = stats if isinstance(stats, LatentStats) and stats.latent_count.size else None
        if latent is not None:
            probs = outcome_probs(theta)
            counts = expected_counts(problem, latent, probs, estimate.pi)
            told = expected_told_apart(problem, latent, probs, estimate.pi)
        else:
            counts, told = observed, told_apart_counts(problem, stats)
        floor = count_floor(estimate.probs, estimate.prob_std, counts, problem.config.identifiable_outcomes, told)
        if boundary.any() or latent is not None or (floor > 1.0).any():
            estimate = estimate.widened(problem, factor=floor, withheld=boundary)
        estimate.extra["boundary_withheld"] = boundary.tolist()
        return estimate

    @staticmethod
    def _maximize(
        problem: IRLDProblem,
        stats: SufficientStats,
        theta0: np.ndarray,
        warm: tuple[np.ndarray | None, float | None],
        H_prev: np.ndarray | None,
        log_beta0: float | None = None,
        coupling: tuple[np.ndarray, float] | None = None,
    ) -> tuple[EDObjective, OptimizeResult]:
        """L-BFGS on J from ``theta0`` (and ``u = log beta`` from ``log_beta0`` if given: the
        result's ``x`` is then ``theta`` flat followed by u); returns the objective (with its
        warm-start state) and the result.  ``warm``: ``(Q0, beta)``, the Q* a warm fit's solves
        start from and the beta it was solved at (``(None, None)``: cold).  ``H_prev`` (the last fit's information of theta,
        marginal over u) and ``coupling`` (its ``(h, h_uu)``, :func:`marginal_neg_hessian`)
        precondition a warm fit with the last fit's joint curvature."""
        objective = make_objective(problem, stats, Q0=warm[0], Q0_beta=warm[1])
        shape = theta0.shape
        n = theta0.size
        u0 = float(np.log(problem.config.beta))

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            if log_beta0 is None:
                out = objective(x.reshape(shape))
                return out.value, out.grad_theta.reshape(-1)
            u = float(np.clip(x[n], -LOG_BETA_BOUND, LOG_BETA_BOUND))
            beta = float(np.exp(u))
            out = objective(x[:n].reshape(shape), beta=beta)
            prior, prior_grad = log_beta_prior(u, u0)
            # dJ/du = beta dJ/dbeta (chain rule through beta = exp(u))
            return out.value + prior, np.append(out.grad_theta.reshape(-1), beta * out.grad_beta + prior_grad)

        scale: np.ndarray | None = None
        if H_prev is not None and np.shape(H_prev) == (n, n):
            scale = hessian_preconditioner(np.asarray(H_prev))  # the last fit's curvature: a few steps
        if scale is None:
            scale = stats_preconditioner(stats, theta0, problem.prior.strength)
        x0: np.ndarray = theta0.reshape(-1)
        if log_beta0 is not None:
            d_u = float(np.sqrt(PRECONDITIONER_FLOOR + stats.n_transitions * LOG_BETA_CURVATURE_PER_TRANSITION))
            joint = None
            if (
                coupling is not None
                and H_prev is not None
                and np.shape(H_prev) == (n, n)
                and np.shape(coupling[0]) == (n,)
                and coupling[1] > 0
            ):
                h, h_uu = np.asarray(coupling[0]), float(coupling[1])
                J = np.empty((n + 1, n + 1))
                J[:n, :n] = np.asarray(H_prev) + np.outer(h, h) / h_uu  # undo the Schur complement
                J[:n, n] = J[n, :n] = h
                J[n, n] = h_uu
                joint = hessian_preconditioner(J)
            if joint is not None:
                scale = joint
            elif np.ndim(scale) == 2:
                L = np.zeros((n + 1, n + 1))
                L[:n, :n] = scale
                L[n, n] = d_u
                scale = L
            else:
                scale = np.append(scale, d_u)
            x0 = np.append(x0, log_beta0)
        return objective, lbfgs_maximize(fun, x0, max_iter=problem.config.max_iter, scale=scale)


BETA_PRIOR_LOG_STD = 1.5
"""Standard deviation of the log-normal prior on beta (``estimate_beta``): a factor of
about 4.5 either way of ``config.beta`` per standard deviation, so the behaviour decides."""
LOG_BETA_BOUND = 8.0
"""``|log beta|`` is kept within this (beta in about [3e-4, 3e3]) while optimising."""
LOG_BETA_CURVATURE_PER_TRANSITION = 0.1
"""Preconditioner of u = log beta: an expected curvature of this much per transition."""
LOG_BETA_STEP = 1e-4
"""Central-difference step in u = log beta for the joint observed information."""


def log_beta_prior(u: float, u0: float) -> tuple[float, float]:
    """``log N(u; u0, BETA_PRIOR_LOG_STD^2)`` up to a constant, and its derivative in u."""
    z = (u - u0) / BETA_PRIOR_LOG_STD
    return -0.5 * z * z, -z / BETA_PRIOR_LOG_STD


def beta_coupling(extra: dict | None) -> tuple[np.ndarray, float] | None:
    """``(h, h_uu)`` of an earlier estimate's joint information (:func:`marginal_neg_hessian`,
    kept in its ``extra``), or None if it has none."""
    h, h_uu = (extra or {}).get("beta_coupling"), (extra or {}).get("beta_curvature")
    return (h, h_uu) if isinstance(h, np.ndarray) and isinstance(h_uu, float) else None


def marginal_neg_hessian(
    objective: EDObjective,
    theta: np.ndarray,
    beta: float,
    H_tt: np.ndarray | None = None,
    coupling: tuple[np.ndarray, float] | None = None,
) -> tuple[np.ndarray, float, tuple[np.ndarray, float]]:
    """The observed information of theta with u = log beta integrated out, and Var(u).

    With the joint information ``[[H_tt, h], [h^T, h_uu]]`` (``H_tt`` from
    :func:`~.laplace.adjoint_neg_hessian` at ``beta``, ``h`` and ``h_uu`` by central
    differences of the exact gradient in u, the prior on u included; ``H_tt`` and
    ``coupling = (h, h_uu)`` given, e.g. the lagged ones of a warm update, are used as
    they are), the marginal
    information of theta is the Schur complement ``H_tt - h h^T / h_uu`` and
    ``Var(u) = 1 / (h_uu - h^T pinv(H_tt) h)`` (NaN when that is not positive).
    """
    u = float(np.log(beta))
    H_tt = adjoint_neg_hessian(objective, theta) if H_tt is None else H_tt
    if coupling is not None:
        return _marginal(H_tt, np.asarray(coupling[0]), float(coupling[1]))

    def grad_u(v: float) -> tuple[np.ndarray, float]:
        b = float(np.exp(v))
        out = objective(
            theta, beta=b, update_warm_start=False, vi_tol=PROBE_VI_TOL, adjoint_rtol=PROBE_ADJOINT_RTOL, vi_max_iter=PROBE_MAX_BACKUPS
        )
        return out.grad_theta.reshape(-1), b * out.grad_beta + log_beta_prior(v, float(np.log(objective.problem.config.beta)))[1]

    g_plus, gu_plus = grad_u(u + LOG_BETA_STEP)
    g_minus, gu_minus = grad_u(u - LOG_BETA_STEP)
    h = -(g_plus - g_minus) / (2 * LOG_BETA_STEP)
    h_uu = -(gu_plus - gu_minus) / (2 * LOG_BETA_STEP)
    return _marginal(H_tt, h, float(h_uu))


def _marginal(H_tt: np.ndarray, h: np.ndarray, h_uu: float) -> tuple[np.ndarray, float, tuple[np.ndarray, float]]:
    """:func:`marginal_neg_hessian`'s Schur complements from the joint information's blocks."""
    if not np.isfinite(h_uu) or h_uu <= 0:
        return H_tt, float("nan"), (h, h_uu)
    schur_u = h_uu - float(h @ np.linalg.pinv(H_tt, rcond=1e-10, hermitian=True) @ h)
    var_u = 1.0 / schur_u if schur_u > 0 else float("nan")
    return H_tt - np.outer(h, h) / h_uu, var_u, (h, h_uu)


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
    problem: IRLDProblem, stats: SufficientStats, starts: list[np.ndarray], runs: list[tuple[EDObjective, OptimizeResult]], log_beta0: float
) -> tuple[list[tuple[EDObjective, OptimizeResult]], list[tuple[EDObjective, OptimizeResult]]]:
    """One more joint run, from the best theta at the configured beta, where every joint run
    ended at a low beta (below ``config.beta / LOW_BETA_RESTART``); ([], []) otherwise.
    Returns that run (to compare with the others) and the fixed-beta runs it took.

    J is multimodal in (theta, beta) jointly: on little data every start can slide to a
    "nearly random person" optimum (beta < 1), where the avoidance that the trap dynamics
    would explain is put down to chance, nats of J below the optimum at a higher beta that
    the warm online path reaches.  The restart first fits theta from every start with beta
    held at ``config.beta``, then frees beta from the best of those; the fit keeps whichever
    run reaches the higher J, so a person who is nearly random keeps the low beta.
    """
    n = starts[0].size
    if max(float(res.x[n]) for _, res in runs) >= log_beta0 - float(np.log(LOW_BETA_RESTART)):
        return [], []
    fixed = [EDEstimator._maximize(problem, stats, theta0, (None, None), None) for theta0 in starts]
    _, best = max(fixed, key=lambda run: -float(run[1].fun))
    return [EDEstimator._maximize(problem, stats, best.x.reshape(starts[0].shape), (None, None), None, log_beta0)], fixed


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
    profile: Callable[[np.ndarray, int, int], float] | None = None,
) -> np.ndarray:
    """(K, A) bool: flagged pairs whose probabilities can move by more than ``2 *
    identifiable_std`` in TV at a cost of at most :data:`~.uncertainty.AMBIGUITY_NATS` of J
    (``value``, at the fit's beta) -- a likelihood-ratio check where the Laplace step is blind.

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
    ambiguity than the profile likelihood would, never more; with ``profile`` (J with row
    ``(k, a)`` held and the rest of tile type k re-fitted, :func:`profiled_value`) a moved
    row that J at the rest held excludes least of the three is tried once more at the profile
    where the row is saturated (:data:`PROFILE_SATURATED`)."""
    c = problem.config
    out = np.zeros(flags.shape, dtype=bool)
    if c.identifiable_std >= 1.0 or not flags.any():
        return out
    probs = outcome_probs(theta)
    stays = np.zeros(N_OUTCOMES)
    stays[STAY] = 1.0
    targets = [problem.prior.mean, np.broadcast_to(stays, probs.shape), np.full(probs.shape, 1.0 / N_OUTCOMES)]
    best = value(theta)
    reach = 2.0 * c.identifiable_std + BOUNDARY_MARGIN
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
            out[k, a] = profile(nearest[1], k, a) >= best - AMBIGUITY_NATS
    probed = flags & (counts < BOUNDARY_COUNT) & ~out
    for k in np.flatnonzero(probed.any(axis=1)):
        for target in targets:
            far = probed[k] & (0.5 * np.abs(target[k] - probs[k]).sum(axis=1) > reach)
            if not far.any():
                continue
            trial = np.array(theta, dtype=np.float64, copy=True)
            trial[k] = np.log(np.maximum(moved_rows(probs[k], target[k], reach), 1e-300))
            if value(trial) >= best - AMBIGUITY_NATS:
                out[k] |= far
    return out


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
    moving = flags[:, STAY] & (1.0 - probs[:, STAY, STAY] > 2.0 * std_limit + BOUNDARY_MARGIN)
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


def profiled_value(objective: EDObjective, theta: np.ndarray, k: int, a: int) -> float:
    """J (at the fit's beta) maximised over the other outcome rows of tile type ``k`` with
    row ``(k, a)`` of ``theta`` held: the profile likelihood of that row within its tile
    type, where actions are latent and another row can take over what the held one
    explained (the stays of a failing move taken by a "stay" action that moves)."""
    from scipy.optimize import minimize

    rows = [b for b in range(theta.shape[1]) if b != a]
    base = np.array(theta, dtype=np.float64, copy=True)

    def negative(x: np.ndarray) -> tuple[float, np.ndarray]:
        trial = base.copy()
        trial[k, rows] = x.reshape(len(rows), -1)
        out = objective(trial, update_warm_start=False)
        return -float(out.value), -np.asarray(out.grad_theta).reshape(base.shape)[k, rows].ravel()

    res = minimize(negative, base[k, rows].ravel(), jac=True, method="L-BFGS-B", options={"maxiter": PROFILE_MAX_ITER})
    return -float(res.fun)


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
