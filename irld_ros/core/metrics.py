"""Metrics against ground truth (thesis Fig. 2.2, 2.3, 4.6-4.8).

- dynamics error: mean total-variation distance ``0.5 * sum_o |p_hat - p_true|`` over
  (tile type, action), reported separately for observed and unobserved tile types;
- prior shift: the same distance between the estimate and the prior mean;
- Q error: mean absolute difference between the Q induced by the estimate and the true Q;
- policy KL: mean over states of ``KL(pi_true(.|s) || pi_hat(.|s))``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .estimators.base import Estimate, IRLDProblem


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


def score(
    estimate: Estimate,
    *,
    problem: IRLDProblem,
    true_probs: np.ndarray,
    observed: np.ndarray,
    Q_true: np.ndarray,
    pi_true: np.ndarray,
    seed: int,
) -> dict[str, Any]:
    """One run record of an estimate scored against the truth: the metrics above, the
    estimate's probabilities, uncertainty and flags (results.json of experiments and bags)."""
    tile_map = problem.tile_map
    record: dict[str, Any] = {
        "method": estimate.method,
        "seed": seed,
        "dynamics_error": dynamics_error(estimate.probs, true_probs, observed),
        "prior_shift": prior_shift(estimate.probs, problem.prior.mean, observed),
        "q_error": q_error(estimate.Q, Q_true),
        "policy_kl": policy_kl(pi_true, estimate.pi),
        "log_likelihood": estimate.log_likelihood["total"],
        "log_likelihood_terms": estimate.log_likelihood,
        "wall_time_s": estimate.wall_time_s,
        "iterations": estimate.iterations,
        "converged": estimate.converged,
        "theta_probs": estimate.probs.tolist(),
        "prob_std": np.nan_to_num(estimate.prob_std, nan=-1.0).tolist(),
        "information_share": {n: float(v) for n, v in zip(tile_map.tile_names, np.nan_to_num(estimate.information_share, nan=0.0))},
        "identifiable": {n: bool(v) for n, v in zip(tile_map.tile_names, estimate.identifiable)},
        "action_information_share": np.nan_to_num(np.asarray(estimate.action_information_share), nan=0.0).tolist(),
        "action_identifiable": np.asarray(estimate.action_identifiable, dtype=bool).tolist(),
        "beta": estimate.beta,
        "beta_std": estimate.beta_std if np.isfinite(estimate.beta_std) else None,
        "observed_tile_types": [n for n, o in zip(tile_map.tile_names, observed) if o],
    }
    R_true = tile_map.reward_of_state
    levels = np.unique(R_true)
    if levels.size >= 2:
        best = R_true == levels[-1]
        runner_up = R_true == levels[-2]
        record["reward_best_cells"] = float(estimate.reward[best].mean())
        record["reward_runner_up_cells"] = float(estimate.reward[runner_up].mean())
    return record
