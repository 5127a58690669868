"""The person's nuisance parameters of a joint ED fit: ``u = log beta`` (eq. 2.1) and ``g = logit gamma`` (eq. 2.8).

With ``estimate_beta`` / ``estimate_gamma`` the optimiser's ``x`` is theta (flat)
followed by the free ones of ``(u, g)`` in that order (the *tail*), each with a normal
prior around its configured value (which is also the cold start):

    u ~ N(log config.beta, BETA_PRIOR_LOG_STD^2),   g ~ N(logit config.gamma, GAMMA_PRIOR_LOGIT_STD^2).

The gradient in the tail is the chain rule through ``beta = exp(u)`` and
``gamma = 1 / (1 + exp(-g))``: ``dJ/du = beta dJ/dbeta`` and ``dJ/dg = gamma (1 - gamma) dJ/dgamma``
(both exact, :mod:`.objective`).  The published uncertainty of theta is the marginal
one, the tail integrated out: the Schur complement of the joint observed information
(:func:`marginal_information`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..config import EstimatorConfig
    from .base import Estimate
    from .objective import ObjectiveValue

BETA_PRIOR_LOG_STD = 1.5
"""Standard deviation of the log-normal prior on beta (``estimate_beta``): a factor of
about 4.5 either way of ``config.beta`` per standard deviation, so the behaviour decides."""
LOG_BETA_BOUND = 8.0
"""``|log beta|`` is kept within this (beta in about [3e-4, 3e3]) while optimising."""
LOG_BETA_CURVATURE_PER_TRANSITION = 0.1
"""Preconditioner of u = log beta: an expected curvature of this much per transition."""
LOG_BETA_STEP = 1e-4
"""Central-difference step in u = log beta for the joint observed information."""
GAMMA_PRIOR_LOGIT_STD = 1.0
"""Standard deviation of the logit-normal prior on gamma (``estimate_gamma``): one standard
deviation around the default 0.9 spans about 0.77-0.96 (horizons of about 4-25 steps), so
the behaviour decides within the horizons people plan over on a building's scale."""
GAMMA_RANGE = (0.5, 0.99)
"""gamma is kept within this while optimising (logit clipped)."""
LOGIT_GAMMA_CURVATURE_PER_TRANSITION = 0.01
"""Preconditioner of g = logit gamma: an expected curvature of this much per transition, the
low end of what was measured at optima (0.012 on the designed map, 0.23-0.42 on random maps):
a preconditioner above the true curvature would stop L-BFGS early (its whitened gradient
reads small), one below only costs iterations."""
LOGIT_GAMMA_STEP = 1e-4
"""Central-difference step in g = logit gamma for the joint observed information."""


def logit(p: float) -> float:
    """``log(p / (1 - p))``."""
    return float(np.log(p) - np.log1p(-p))


def normal_log_prior(v: float, centre: float, std: float) -> tuple[float, float]:
    """``log N(v; centre, std^2)`` up to a constant, and its derivative in v."""
    z = (v - centre) / std
    return -0.5 * z * z, -z / std


def log_beta_prior(u: float, u0: float) -> tuple[float, float]:
    """The prior on u = log beta (:data:`BETA_PRIOR_LOG_STD`) and its derivative."""
    return normal_log_prior(u, u0, BETA_PRIOR_LOG_STD)


@dataclass(frozen=True)
class Nuisance:
    """The free ones of ``(u, g)`` of a fit and their prior centres (None: held at the configured value).

    Attributes:
        u0: log of the configured beta with ``estimate_beta``, else None.
        g0: logit of the configured gamma with ``estimate_gamma``, else None.
    """

    u0: float | None
    g0: float | None

    @staticmethod
    def of(config: EstimatorConfig) -> Nuisance:
        """The nuisance parameters ``config`` frees (ED: ``estimate_beta``, ``estimate_gamma``)."""
        return Nuisance(
            float(np.log(config.beta)) if config.estimate_beta else None,
            logit(config.gamma) if config.estimate_gamma else None,
        )

    @property
    def size(self) -> int:
        """How many parameters follow theta in ``x``."""
        return (self.u0 is not None) + (self.g0 is not None)

    @property
    def beta_index(self) -> int | None:
        """Index of u in the tail (None: beta held)."""
        return 0 if self.u0 is not None else None

    @property
    def gamma_index(self) -> int | None:
        """Index of g in the tail (None: gamma held)."""
        return None if self.g0 is None else int(self.u0 is not None)

    def start(self, warm_start: Estimate | None) -> np.ndarray:
        """The tail a fit starts from: a warm start's beta and gamma where it has them, else the prior centres."""
        out = []
        if self.u0 is not None:
            b = float("nan") if warm_start is None else float(warm_start.beta)
            out.append(float(np.log(b)) if np.isfinite(b) and b > 0 else self.u0)
        if self.g0 is not None:
            g = float("nan") if warm_start is None else float(warm_start.gamma)
            out.append(logit(g) if np.isfinite(g) and 0 < g < 1 else self.g0)
        return np.asarray(out, dtype=np.float64)

    def values(self, tail: np.ndarray) -> tuple[float | None, float | None]:
        """``(beta, gamma)`` of a tail, each clipped to its range (None where held)."""
        beta = gamma = None
        if self.u0 is not None:
            beta = float(np.exp(np.clip(tail[0], -LOG_BETA_BOUND, LOG_BETA_BOUND)))
        if self.g0 is not None:
            lo, hi = logit(GAMMA_RANGE[0]), logit(GAMMA_RANGE[1])
            gamma = float(1.0 / (1.0 + np.exp(-np.clip(tail[-1], lo, hi))))
        return beta, gamma

    def log_prior(self, tail: np.ndarray) -> tuple[float, np.ndarray]:
        """The tail's log prior (module docstring) and its gradient."""
        value, grad = 0.0, np.zeros(self.size)
        if self.u0 is not None:
            value, grad[0] = log_beta_prior(float(tail[0]), self.u0)
        if self.g0 is not None:
            v, grad[-1] = normal_log_prior(float(tail[-1]), self.g0, GAMMA_PRIOR_LOGIT_STD)
            value += v
        return value, grad

    def tail_gradient(self, out: ObjectiveValue, beta: float | None, gamma: float | None) -> np.ndarray:
        """dJ/d(tail) from an evaluation's exact dJ/dbeta and dJ/dgamma (chain rule; prior not included)."""
        grad = []
        if beta is not None:
            grad.append(beta * out.grad_beta)
        if gamma is not None:
            grad.append(gamma * (1.0 - gamma) * out.grad_gamma)
        return np.asarray(grad, dtype=np.float64)

    def preconditioner(self, n_transitions: float, floor: float) -> np.ndarray:
        """The tail's diagonal preconditioner: the square root of its expected curvature."""
        d = []
        if self.u0 is not None:
            d.append(np.sqrt(floor + n_transitions * LOG_BETA_CURVATURE_PER_TRANSITION))
        if self.g0 is not None:
            d.append(np.sqrt(floor + n_transitions * LOGIT_GAMMA_CURVATURE_PER_TRANSITION))
        return np.asarray(d, dtype=np.float64)

    def steps(self) -> np.ndarray:
        """Central-difference steps of the tail."""
        return np.asarray(([LOG_BETA_STEP] if self.u0 is not None else []) + ([LOGIT_GAMMA_STEP] if self.g0 is not None else []))


def marginal_information(H_tt: np.ndarray, C: np.ndarray, N: np.ndarray, informed: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The observed information of theta with the tail integrated out, and the tail's covariance.

    The joint information is ``[[H_tt, C], [C^T, N]]`` (C: (P, m), N: (m, m)); the marginal
    information of theta is its Schur complement ``H_tt - C N^-1 C^T``, and the tail's
    covariance ``(N - C^T H_tt^+ C)^-1`` with ``H_tt^+`` the inverse on the eigen-directions of
    ``H_tt`` whose curvature exceeds ``informed`` (the prior's own, e.g. the Dirichlet
    pseudo-count): along the others (a never-entered tile type's logits, where J is flat or
    curves up at the fit) the Laplace step does not hold and they are left out (NaN where the
    result is not positive definite).  Where N itself is not positive definite the data and
    prior do not pin the tail at this point, and ``H_tt`` is returned as it is (with a NaN
    covariance).
    """
    m = N.shape[0]
    nan = np.full((m, m), np.nan)
    if m == 0:
        return H_tt, nan
    N = 0.5 * (N + N.T)
    if not np.all(np.isfinite(N)) or np.linalg.eigvalsh(N)[0] <= 0:
        return H_tt, nan
    marginal = H_tt - C @ np.linalg.solve(N, C.T)
    w, V = np.linalg.eigh(0.5 * (H_tt + H_tt.T))
    keep = w > max(1e-10 * float(np.max(np.abs(w))), informed)
    proj = V[:, keep].T @ C
    schur = N - proj.T @ (proj / w[keep, None])
    schur = 0.5 * (schur + schur.T)
    cov = np.linalg.inv(schur) if np.linalg.eigvalsh(schur)[0] > 0 else nan
    return 0.5 * (marginal + marginal.T), cov
