"""Metrics against ground truth (thesis Fig. 2.2, 2.3, 4.6-4.8).

- dynamics error: mean total-variation distance ``0.5 * sum_o |p_hat - p_true|`` over
  (tile type, action), reported separately for observed and unobserved tile types;
- prior shift: the same distance between the estimate and the prior mean;
- Q error: mean absolute difference between the Q induced by the estimate and the true Q;
- policy KL: mean over states of ``KL(pi_true(.|s) || pi_hat(.|s))``.
"""

from __future__ import annotations

import numpy as np


def tv_distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Total-variation distance along the last axis."""
    return 0.5 * np.abs(p - q).sum(axis=-1)


def tile_tv(probs: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Mean TV distance over actions, per tile type: (K, A, O) x 2 -> (K,)."""
    return np.asarray(tv_distance(probs, other).mean(axis=1))


def split_mean(per_tile: np.ndarray, observed: np.ndarray) -> dict[str, float | None]:
    """Mean of a (K,) metric over observed and unobserved tile types (None if empty)."""
    out: dict[str, float | None] = {}
    for key, sel in (("observed", observed), ("unobserved", ~observed)):
        out[key] = float(per_tile[sel].mean()) if np.any(sel) else None
    return out


def dynamics_error(probs: np.ndarray, true_probs: np.ndarray, observed: np.ndarray) -> dict[str, float | None]:
    """Mean TV distance to the truth over (k, a), split by observed tile types."""
    return split_mean(tile_tv(probs, true_probs), observed)


def prior_shift(probs: np.ndarray, prior_mean: np.ndarray, observed: np.ndarray) -> dict[str, float | None]:
    """Mean TV distance between the estimate and the prior mean, split likewise."""
    return split_mean(tile_tv(probs, prior_mean), observed)


def q_error(Q: np.ndarray, Q_true: np.ndarray) -> float:
    """Mean absolute Q-value error over all (s, a)."""
    return float(np.mean(np.abs(Q - Q_true)))


def policy_kl(pi_true: np.ndarray, pi: np.ndarray) -> float:
    """Mean over states of KL(pi_true || pi)."""
    p = np.maximum(pi_true, 1e-300)
    q = np.maximum(pi, 1e-300)
    return float(np.mean(np.sum(pi_true * (np.log(p) - np.log(q)), axis=1)))
