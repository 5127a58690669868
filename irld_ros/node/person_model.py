"""The person model: one estimate as the fields of ``irld_msgs/msg/PersonModel`` (no rclpy).

:func:`person_model_fields` is the one place the estimate becomes those fields: the node's
``~/person_model`` (:meth:`irld_ros.node.worker.CurrentEstimate.person_model`, sent by
:func:`irld_ros.ros.convert.person_model_msg`), the bags that record it
and ``irld-ros estimate --out`` (its ``person_model`` entry) all write what it returns, so
online and offline consumers read one schema.  Arrays are flat and row-major over
(tile type k, action a, outcome o), as the message defines them::

    probs[(k * A + a) * O + o] = P(outcome o | tile type k, intended action a)
    action_identifiable[k * A + a]

Before the first estimate the fields say so: ``sequence`` -1, the probabilities NaN,
every flag False.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.estimators import Estimate
from ..core.gridworld import ACTIONS

FIELDS = (
    "sequence",
    "method",
    "status",
    "converged",
    "tile_types",
    "actions",
    "outcomes",
    "probs",
    "prob_std",
    "action_identifiable",
    "identifiable",
    "beta",
    "beta_std",
    "gamma",
    "backup",
    "n_transitions",
    "n_episodes",
)
"""The fields of ``PersonModel`` but its header, in the message's order."""


def fit_status(method: str, n_transitions: int, iterations: int, converged: bool) -> str:
    """The status of a fit that gave an estimate (the node's ``last_update_result``)."""
    return f"ok: {method} on {n_transitions} transitions, {iterations} iterations, converged={converged}"


def person_model_fields(
    estimate: Estimate | None,
    *,
    tile_names: tuple[str, ...],
    sequence: int,
    status: str,
    gamma: float,
    backup: str,
    n_transitions: int,
    n_episodes: int,
    method: str = "",
) -> dict[str, Any]:
    """The ``PersonModel`` fields (:data:`FIELDS`) of ``estimate`` on a map of ``tile_names``.

    ``sequence``: the sequence number of the newest transition the estimate used (-1: none);
    ``status``: the last update's result; ``gamma`` and ``backup``: the person model the fit
    assumed (``gamma``: where the estimate has no gamma of its own, ``estimate_gamma``); ``method``: the estimator when there is no estimate yet.  Lists of plain
    Python values (JSON-ready; NaN where a value is not computed).
    """
    K, A = len(tile_names), len(ACTIONS)
    if estimate is None:
        probs = prob_std = np.full((K, A, A), np.nan)
        action_known = np.zeros((K, A), dtype=bool)
        known = np.zeros(K, dtype=bool)
        beta = beta_std = math.nan
        converged = False
    else:
        method = estimate.method
        probs, prob_std = np.asarray(estimate.probs, dtype=np.float64), np.asarray(estimate.prob_std, dtype=np.float64)
        action_known = np.asarray(estimate.action_identifiable, dtype=bool)
        known = np.asarray(estimate.identifiable, dtype=bool)
        beta, beta_std, converged = float(estimate.beta), float(estimate.beta_std), bool(estimate.converged)
        gamma = float(estimate.gamma) if np.isfinite(estimate.gamma) else gamma  # the fit's (estimate_gamma)
    return {
        "sequence": int(sequence) if estimate is not None else -1,
        "method": str(method),
        "status": str(status),
        "converged": converged,
        "tile_types": list(tile_names),
        "actions": list(ACTIONS),
        "outcomes": list(ACTIONS),
        "probs": probs.reshape(-1).tolist(),
        "prob_std": prob_std.reshape(-1).tolist(),
        "action_identifiable": [bool(v) for v in action_known.reshape(-1)],
        "identifiable": [bool(v) for v in known],
        "beta": beta,
        "beta_std": beta_std,
        "gamma": float(gamma),
        "backup": str(backup),
        "n_transitions": int(n_transitions),
        "n_episodes": int(n_episodes),
    }


def probs_of_fields(fields: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(probs, prob_std)`` of person-model fields as (K, A, O) arrays."""
    shape = (len(fields["tile_types"]), len(fields["actions"]), len(fields["outcomes"]))
    return np.asarray(fields["probs"], dtype=np.float64).reshape(shape), np.asarray(fields["prob_std"], dtype=np.float64).reshape(shape)
