"""Choosing the prior strength from the demonstrations alone: K-fold cross-validation.

The Dirichlet prior (:class:`~irld_ros.core.dynamics.DirichletPrior`) has one free
number, its strength in pseudo-counts per (tile type, action).  Nothing in the thesis
fixes it, and for a tile type seen only through the person's avoidance of it, it
decides how far the indirect evidence may move the estimate.  This module scores a
strength by the held-out predictive log-likelihood of whole demonstrations,

    CV(c) = sum_k [ L_pi(theta_c^{-k}; D_k) + L_T(theta_c^{-k}; D_k) ]      (eq. 2.10)

where theta_c^{-k} is the estimate fitted with strength c on every episode outside fold
k, and D_k is fold k.  No ground truth is used, so the same score can choose the
strength for real people.  Folds are drawn over episodes, not transitions, because the
steps of one episode are not independent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..demos import Transitions
from ..errors import ParameterError
from .base import IRLDProblem, SufficientStats
from .methods import make_estimator
from .objective import EDObjective


def episode_folds(episode: np.ndarray, n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """Fold index (0..n_folds-1) of each transition; every episode lies in one fold.

    Episodes are shuffled and dealt round-robin, so fold sizes differ by at most one episode.
    """
    ids = np.unique(episode)
    if not isinstance(n_folds, int) or n_folds < 2:
        raise ParameterError(f"cross-validation needs at least 2 folds, got {n_folds!r}")
    if ids.size < n_folds:
        raise ParameterError(f"cross-validation with {n_folds} folds needs at least {n_folds} episodes, the data have {ids.size}")
    fold_of_episode = rng.permutation(ids.size) % n_folds
    return fold_of_episode[np.searchsorted(ids, episode)]


def with_weights(data: Transitions, keep: np.ndarray) -> Transitions:
    """``data`` with the rows where ``keep`` is False given weight 0 (they then count for nothing)."""
    return Transitions(data.s, data.a, data.s_next, data.episode, np.where(keep, data.weight, 0.0))


def held_out_log_likelihood(problem: IRLDProblem, data: Transitions, folds: np.ndarray) -> float:
    """``CV`` of the module docstring for one problem (one prior strength).

    The held-out score is the data terms only, action and transition, under the
    fitted dynamics, the fitted reward (the map's, except for SERD) and the fitted beta
    (the configured one unless ``estimate_beta``); the prior is not part of the prediction.
    """
    total = 0.0
    estimator = make_estimator(problem.config.method)
    for k in np.unique(folds):
        estimate = estimator.fit(problem, with_weights(data, folds != k))
        test = SufficientStats.from_transitions(problem.tile_map, with_weights(data, folds == k))
        beta = estimate.beta if np.isfinite(estimate.beta) else None  # the fit's beta and gamma (estimate_beta, estimate_gamma)
        gamma = estimate.gamma if np.isfinite(estimate.gamma) else None
        terms = EDObjective(problem, test)(estimate.theta, estimate.reward, need_grad=False, beta=beta, gamma=gamma).terms
        total += terms["action"] + terms["transition"]
    return float(total)


@dataclass(frozen=True)
class PriorStrengthScores:
    """Held-out log-likelihood of each candidate prior strength on one data set."""

    strengths: tuple[float, ...]
    held_out_log_likelihood: tuple[float, ...]

    @property
    def best(self) -> float:
        """The strength with the highest held-out log-likelihood."""
        return self.strengths[int(np.argmax(self.held_out_log_likelihood))]


def score_prior_strengths(
    problem: IRLDProblem, data: Transitions, strengths: Sequence[float], *, n_folds: int = 5, seed: int = 0
) -> PriorStrengthScores:
    """Cross-validate every strength in ``strengths`` on the same folds (drawn from ``seed``)."""
    if len(strengths) == 0:
        raise ParameterError("give at least one prior strength to score")
    folds = episode_folds(data.episode, n_folds, np.random.default_rng(seed))
    scores = []
    for c in strengths:
        candidate = IRLDProblem.create(problem.tile_map, problem.config.with_updates(prior_strength=float(c)))
        scores.append(held_out_log_likelihood(candidate, data, folds))
    return PriorStrengthScores(tuple(float(c) for c in strengths), tuple(scores))
