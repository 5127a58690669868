"""Soft value iteration with the thesis's three backups (eq. 2.1-2.5, 2.8).

Arrays: ``R[s]`` reward per state; ``P[s, a, o]`` outcome probabilities of state s
(``p[tile(s), a, o]``); ``succ[s, o]`` successor of s under relative outcome o;
``Q[s, a]``, ``V[s]``, ``pi[s, a]``.

    Q(s, a) = R(s) + gamma * sum_o P[s, a, o] V(succ[s, o])                  (2.8)
    pi(a | s) = exp(beta Q(s, a)) / sum_a' exp(beta Q(s, a'))                (2.1)
    V_boltzmann(s) = sum_a pi(a | s) Q(s, a)                                 (2.3)
    V_lse(s)       = log(sum_a exp(beta Q(s, a))) / beta                     (2.4)
    V_mellowmax(s) = log(mean_a exp(beta Q(s, a))) / beta                    (2.5)

The log-sum-exp and mellowmax backups are gamma-contractions; the Boltzmann one is not
(it may have several fixed points), so its iteration is damped and reports whether it
converged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ParameterError

BACKUPS = ("boltzmann", "lse", "mellowmax")


def check_beta_gamma(beta: float, gamma: float) -> None:
    """Validate the rationality coefficient and discount (one clear error each)."""
    if isinstance(beta, bool) or not isinstance(beta, (int, float)) or not np.isfinite(beta) or beta <= 0:
        raise ParameterError(f"beta (rationality) must be a finite number > 0, got {beta!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma < 1.0:
        raise ParameterError(f"gamma (discount) must be in (0, 1), got {gamma!r}")


def check_backup(backup: str) -> str:
    """Validate a backup name."""
    if backup not in BACKUPS:
        raise ParameterError(f"backup must be one of {', '.join(BACKUPS)}, got {backup!r}")
    return backup


def policy(Q: np.ndarray, beta: float) -> np.ndarray:
    """Boltzmann policy ``pi[s, a] = softmax_a(beta * Q[s, a])`` (eq. 2.1)."""
    z = beta * (Q - Q.max(axis=1, keepdims=True))
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def soft_value(Q: np.ndarray, beta: float, backup: str) -> np.ndarray:
    """Soft state value ``V[s]`` of ``Q`` under a backup (eq. 2.3, 2.4 or 2.5)."""
    if backup == "boltzmann":
        return np.sum(policy(Q, beta) * Q, axis=1)
    m = Q.max(axis=1)
    lse = m + np.log(np.sum(np.exp(beta * (Q - m[:, None])), axis=1)) / beta
    if backup == "lse":
        return lse
    return lse - np.log(Q.shape[1]) / beta


def value_jacobian(Q: np.ndarray, V: np.ndarray, beta: float, backup: str) -> np.ndarray:
    """``w[s, a] = dV(s) / dQ(s, a)`` of the backup.

    For log-sum-exp and mellowmax this is the policy pi (eq. 2.12's expectation); for
    the Boltzmann backup it is ``pi * (1 + beta * (Q - V))``.
    """
    pi = policy(Q, beta)
    if backup == "boltzmann":
        return pi * (1.0 + beta * (Q - V[:, None]))
    return pi


def bellman_backup(V: np.ndarray, R: np.ndarray, P: np.ndarray, succ: np.ndarray, gamma: float) -> np.ndarray:
    """``Q[s, a] = R[s] + gamma * sum_o P[s, a, o] V[succ[s, o]]`` (eq. 2.8)."""
    V_next = V[succ]  # (S, O)
    return R[:, None] + gamma * np.einsum("sao,so->sa", P, V_next, optimize=True)


@dataclass
class SoftVIResult:
    """Fixed point of soft value iteration.

    Attributes:
        Q: (S, A) soft Q-values; V: (S,) soft values; pi: (S, A) Boltzmann policy.
        iterations: backups performed; converged: reached the tolerance;
        residual: final sup-norm change of Q between backups.
    """

    Q: np.ndarray
    V: np.ndarray
    pi: np.ndarray
    iterations: int
    converged: bool
    residual: float


def soft_value_iteration(
    R: np.ndarray,
    P: np.ndarray,
    succ: np.ndarray,
    *,
    beta: float,
    gamma: float,
    backup: str = "lse",
    tol: float = 1e-10,
    max_iter: int = 100_000,
    Q0: np.ndarray | None = None,
) -> SoftVIResult:
    """Iterate the soft Bellman backup (eq. 2.8 with 2.3/2.4/2.5) to a fixed point.

    Stops when the sup-norm distance to the fixed point, bounded by
    ``gamma / (1 - gamma) * max|Q_new - Q|`` for the contracting backups, is below
    ``tol``.  ``Q0`` warm-starts the iteration (e.g. from the previous estimate).
    The Boltzmann backup is damped (step 0.5) since it is not a contraction.
    """
    check_beta_gamma(beta, gamma)
    check_backup(backup)
    S, A = P.shape[0], P.shape[1]
    Q = np.zeros((S, A)) if Q0 is None else np.array(Q0, dtype=np.float64, copy=True)
    bound = gamma / (1.0 - gamma)
    step = 0.5 if backup == "boltzmann" else 1.0
    residual = np.inf
    for it in range(1, max_iter + 1):
        Q_new = bellman_backup(soft_value(Q, beta, backup), R, P, succ, gamma)
        diff = Q_new - Q
        residual = float(np.max(np.abs(diff)))
        Q = Q + step * diff if step != 1.0 else Q_new
        if residual * bound <= tol:
            V = soft_value(Q, beta, backup)
            return SoftVIResult(Q, V, policy(Q, beta), it, True, residual)
    V = soft_value(Q, beta, backup)
    return SoftVIResult(Q, V, policy(Q, beta), max_iter, False, residual)
