"""Shared fitting machinery: L-BFGS maximisation and assembling an :class:`Estimate`.

Preconditioning.  The logits are badly scaled: a land logit is pinned by hundreds of
observed transitions, a pit logit only by the prior and the action likelihood.  With a
diagonal scale ``d`` (:func:`diagonal_preconditioner`, from the closed-form curvature of
the transition likelihood and the prior) L-BFGS runs in ``y = d * theta``, where the
Hessian is near the identity; a warm start may instead give the Cholesky factor of the
previous estimate's observed information (:func:`hessian_preconditioner`).

Stopping rule.  With a preconditioner L-BFGS stops at ``max |dJ/dy| <= GTOL_WHITENED``,
or when one iteration improves J by less than ``FTOL`` relative.  Where the scale
whitens the Hessian the remaining gain is about ``P * GTOL_WHITENED**2 / 2`` nats for P
parameters, far below the width of a 95 % likelihood-ratio interval (about 2 nats); the
diagonal scale of a cold fit does not whiten it everywhere (beta's coupling to the logits,
the pooling prior): on bench_core's 64^2 map with 100 episodes a cold ED fit stops 2.8
nats below what ``GTOL_WHITENED / 10`` reaches (41 against 156 iterations, 0.5 against
1.4 s), on its 32^2 map 0.09 nats below.  Without one (the MLE, whose start is the
closed-form optimum up to walls) it stops at the absolute :data:`GTOL_UNSCALED` / :data:`FTOL_UNSCALED`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg
import scipy.optimize

from ..blas import single_threaded_blas
from ..dynamics import outcome_probs
from ..planning import SoftVIResult
from .base import Estimate, IRLDProblem, SufficientStats
from .uncertainty import laplace_uncertainty, logit_hessian

FTOL = 1e-10
"""With a preconditioner: L-BFGS also stops when one iteration changes J by less than this, relative to |J|."""
GTOL_WHITENED = 3e-2
"""With a preconditioner: stop when max |dJ/dy| <= this (y = d * theta); where ``d``
whitens the Hessian the remaining gain is then about ``P * GTOL_WHITENED**2 / 2`` nats
(0.02 nats for P = 50 logits), and more where it does not (module docstring)."""
GTOL_UNSCALED = 1e-7
"""Without a preconditioner: stop when max |dJ/dtheta| <= this ..."""
FTOL_UNSCALED = 1e-13
"""... or when one iteration changes J by less than this, relative to |J|."""
PRECONDITIONER_FLOOR = 1.0
"""Curvature added to every logit's diagonal (the action likelihood's, unknown a priori)."""


def diagonal_preconditioner(counts: np.ndarray, probs: np.ndarray, prior_strength: float) -> np.ndarray:
    """``d[k, a, o] = sqrt((n[k, a] + c) p (1 - p) + floor)``: the diagonal curvature of
    ``L_T + log prior`` in the logits (n observed transitions of (k, a), c pseudo-counts),
    plus :data:`PRECONDITIONER_FLOOR`; shape of ``probs`` (K, A, O)."""
    return np.sqrt((np.asarray(counts)[..., None] + prior_strength) * probs * (1.0 - probs) + PRECONDITIONER_FLOOR)


def stats_preconditioner(stats: SufficientStats, theta: np.ndarray, prior_strength: float) -> np.ndarray:
    """:func:`diagonal_preconditioner` at logits ``theta`` (K, A, O) with the observed
    transition counts per (tile type, action) of ``stats``; flat, like the L-BFGS vector."""
    counts = np.zeros(theta.shape[:2])
    np.add.at(counts, (stats.group_k, stats.group_a), stats.group_count)
    return diagonal_preconditioner(counts, outcome_probs(theta), prior_strength).reshape(-1)


def hessian_preconditioner(neg_hessian: np.ndarray, floor: float = PRECONDITIONER_FLOOR) -> np.ndarray | None:
    """Lower Cholesky factor of ``H + floor * I`` (H made positive semi-definite first),
    or None if H is unusable.  The floor covers H's softmax null directions."""
    H = 0.5 * (neg_hessian + neg_hessian.T)
    if not np.all(np.isfinite(H)):
        return None
    eigval, eigvec = np.linalg.eigh(H)
    H_psd = (eigvec * np.clip(eigval, 0.0, None)) @ eigvec.T
    try:
        return np.asarray(np.linalg.cholesky(H_psd + floor * np.eye(H.shape[0])))
    except np.linalg.LinAlgError:
        return None


def lbfgs_maximize(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    *,
    max_iter: int,
    scale: np.ndarray | None = None,
) -> scipy.optimize.OptimizeResult:
    """Maximise ``fun`` (value, gradient) with L-BFGS from ``x0``.

    ``scale`` (same size as x) runs L-BFGS in ``y = scale * x``; a lower-triangular
    (n, n) ``scale`` L (a Cholesky factor of an approximate negative Hessian, e.g. the
    previous estimate's) runs it in ``y = L^T x``.  Either stops on the whitened
    gradient; without ``scale`` the tolerances are absolute (module docstring).  The
    result's ``x`` is always in the original coordinates.
    """
    if scale is not None and np.ndim(scale) == 2:
        L = np.asarray(scale, dtype=np.float64)

        def to_x(y: np.ndarray) -> np.ndarray:
            return np.asarray(scipy.linalg.solve_triangular(L, y, trans="T", lower=True))

        def to_y(x: np.ndarray) -> np.ndarray:
            return L.T @ x

        def grad_y(g: np.ndarray) -> np.ndarray:
            return np.asarray(scipy.linalg.solve_triangular(L, g, lower=True))

        def grad_x(g: np.ndarray) -> np.ndarray:
            return L @ g
    else:
        d = np.ones_like(x0, dtype=np.float64) if scale is None else np.asarray(scale, dtype=np.float64).reshape(x0.shape)

        def to_x(y: np.ndarray) -> np.ndarray:
            return y / d

        def to_y(x: np.ndarray) -> np.ndarray:
            return x * d

        def grad_y(g: np.ndarray) -> np.ndarray:
            return g / d

        def grad_x(g: np.ndarray) -> np.ndarray:
            return g * d

    def neg(y: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = fun(to_x(y))
        return -value, -grad_y(grad)

    if scale is not None:
        options = {"maxiter": max_iter, "gtol": GTOL_WHITENED, "ftol": FTOL, "maxcor": 20}
    else:
        options = {"maxiter": max_iter, "gtol": GTOL_UNSCALED, "ftol": FTOL_UNSCALED, "maxcor": 20}
    y0 = to_y(x0)
    with single_threaded_blas():
        first = neg(y0)
        c = newton_first_step_scale(first[1]) if scale is not None and np.ndim(scale) == 2 else 1.0
        z0 = y0 / c

        def neg_z(z: np.ndarray) -> tuple[float, np.ndarray]:  # L-BFGS runs in z = y / c
            value, grad = first if np.array_equal(z, z0) else neg(c * z)
            return value, c * grad

        options["gtol"] *= c
        res = scipy.optimize.minimize(neg_z, z0, jac=True, method="L-BFGS-B", options=options)
    res.x = to_x(c * res.x)
    if "jac" in res:
        res.jac = grad_x(res.jac / c)
    return res


def newton_first_step_scale(grad_y: np.ndarray) -> float:
    """The scale c of coordinates ``z = y / c`` in which L-BFGS's first step is the Newton step.

    L-BFGS-B's first iteration has no curvature pairs yet and tries a step of unit length
    along the gradient.  In coordinates whitened by the previous estimate's Hessian
    (H_y ~ I) the Newton step is the gradient itself, typically far shorter than 1 after one
    new episode, so the unit step overshoots and the line search spends one or two more
    evaluations backtracking.  With ``c = ||g_y||`` (for ``0 < ||g_y|| < 1``; 1 otherwise)
    the unit step in z is the step ``g_y`` in y; from the second iteration on L-BFGS
    scales itself by its curvature pairs, and the stopping rule is scaled with c.
    """
    norm = float(np.linalg.norm(grad_y))
    return norm if np.isfinite(norm) and 0.0 < norm < 1.0 else 1.0


def assemble_estimate(
    method: str,
    problem: IRLDProblem,
    theta: np.ndarray,
    *,
    grad_theta: Callable[[np.ndarray], np.ndarray],
    terms: dict[str, float],
    reward: np.ndarray,
    iterations: int,
    converged: bool,
    message: str,
    t0: float,
    Q0: np.ndarray | None = None,
    extra: dict | None = None,
    neg_hessian: Callable[[np.ndarray], np.ndarray] | None = None,
    vi: SoftVIResult | None = None,
    ambiguous: np.ndarray | None = None,
) -> Estimate:
    """Estimate with the induced Q / V / pi and Laplace uncertainty at ``theta``.

    ``grad_theta`` is the exact gradient of J in theta (the reward held fixed); the
    observed information is its finite-difference Jacobian (:func:`logit_hessian`),
    or ``neg_hessian(theta)`` where the caller has a faster route to the same matrix
    (:meth:`~.objective.EDObjective.neg_hessian`).  ``vi``: the soft Bellman fixed point at
    ``theta`` and ``reward`` where the caller has it (else solved here, from ``Q0``);
    ``ambiguous``: pairs no flag may claim (:func:`~.uncertainty.ambiguous_pairs`).
    """
    with single_threaded_blas():
        probs = outcome_probs(theta)
        if vi is None:
            vi = problem.solve(probs, R=reward, Q0=Q0)
        uncertainty = None
        if problem.config.uncertainty == "laplace":
            H = neg_hessian(theta) if neg_hessian is not None else -logit_hessian(grad_theta, theta)
            uncertainty = laplace_uncertainty(H, probs, problem.prior)
            extra = dict(extra or {}) | {"neg_hessian": H}
    return Estimate.from_fit(
        method,
        problem,
        theta=theta,
        probs=probs,
        uncertainty=uncertainty,
        reward=reward,
        Q=vi.Q,
        V=vi.V,
        pi=vi.pi,
        log_likelihood=terms,
        iterations=iterations,
        converged=converged,
        t0=t0,
        message=message,
        extra=extra,
        ambiguous=ambiguous,
    )
