"""Laplace uncertainty of outcome probabilities and per-tile-type identifiability.

At the MAP theta_hat, the posterior over logits is approximated by a Gaussian with
covariance ``Sigma = pinv(H)``, ``H = -d^2 J / d theta^2`` (observed information of the
likelihood plus the prior).  ED computes H by second-order adjoints through the fixed
point (:mod:`.laplace`); the other estimators by finite differences of the *exact*
gradient.  :func:`logit_hessian` (the finite-difference route) exploits that J depends on
each softmax row ``theta[k, a, :]`` only up to a constant shift, so ``H 1_{k,a} = 0``
exactly: it probes 4 of the 5 logits of every (k, a) with one-sided differences and
completes the fifth column from the null direction: ``K * 20 + 1`` gradient
evaluations, where central differences of every logit take ``2 * K * 25`` (each probe
warm-starts from the optimum's Q* and adjoint, so it costs about one sparse solve).
It is the observed information, not a Gauss-Newton / Fisher approximation.
Probabilities follow by the delta method, ``Cov(p[k, a]) = J_p Sigma_ka J_p^T`` with
the softmax Jacobian ``J_p = diag(p) - p p^T``.  Where H has negative eigenvalues (the
fit stopped at a saddle of J, not a maximum) the Gaussian approximation does not hold:
along a direction of negative curvature only the prior's curvature is counted, so the
probabilities it moves get at least the variance the prior alone would give them there
(infinite without a prior), never the negative variance that clipping would turn into
certainty.

The prior alone has information ``c * J_p`` per (k, a) (Dirichlet pseudo-counts c), so
its probability covariance is ``J_p / c``.  The *information share* of (tile type k,
action a) is ``1 - tr Cov_post(p_ka) / tr Cov_prior(p_ka)``, and that of tile type k the
same ratio of the traces summed over its actions: 0 when the data say nothing (the
posterior is the prior), near 1 when the data pin the dynamics down.

Identifiability (:func:`identifiability`, the one rule): (tile type k, action a) is
identifiable when its information share is at least ``EstimatorConfig.identifiable_share``
and, where ``EstimatorConfig.identifiable_std`` is below 1, the posterior standard
deviation of the probability that the action has its intended outcome (``p[k, a, a]``,
what the capability map summarises; with ``identifiable_outcomes: all``, of every one of
its five outcomes) is at most that limit (:func:`rule_std`); a share or std that was not
computed (NaN) never is.  The share measures information relative to the prior,
so with a weak prior any evidence at all passes it; the std limit is an absolute
criterion (chosen on the validation seeds of ``irld-ros calibrate``).  Tile type k is identifiable when every one
of its four moves (up, right, down, left) is: a tile type whose "left" the data never
inform is not identified, however well its other actions are.  (Stay is left out of the
tile-type flag: it never moves, and what a planner reads from a tile type, the capability
map, summarises the four moves.)  Every estimator's flags come from that one function,
through :meth:`~.base.Estimate.from_fit`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..config import IDENTIFIABLE_OUTCOMES
from ..dynamics import DirichletPrior


class Uncertainty(NamedTuple):
    """Per-parameter uncertainty of an estimate.

    Attributes:
        prob_std: (K, A, O) posterior standard deviation of each outcome probability.
        information_share: (K,) share of each tile type's posterior information that
            comes from the data (module docstring).
        action_share: (K, A) the same share per (tile type, action); None where an
            estimator knows only the per-tile-type share (every action then gets it).
    """

    prob_std: np.ndarray
    information_share: np.ndarray
    action_share: np.ndarray | None = None

    @staticmethod
    def not_computed(shape: tuple[int, ...]) -> Uncertainty:
        """NaN everywhere, for probabilities of ``shape`` (K, A, O): nothing is identifiable."""
        return Uncertainty(np.full(shape, np.nan), np.full(shape[0], np.nan), np.full(shape[:2], np.nan))

    def per_action_share(self) -> np.ndarray:
        """(K, A) information share per (tile type, action): ``action_share``, or the tile
        type's share for each of its actions where only that is known."""
        if self.action_share is not None:
            return np.asarray(self.action_share, dtype=np.float64)
        share = np.asarray(self.information_share, dtype=np.float64)
        return np.repeat(share[:, None], self.prob_std.shape[1], axis=1)


N_MOVES = 4
"""The actions that move (up, right, down, left): actions ``0 .. N_MOVES - 1``."""


class Identifiability(NamedTuple):
    """What the data identify.

    Attributes:
        actions: (K, A) bool, (tile type, action) identifiable.
        tile_types: (K,) bool, every move of the tile type identifiable.
    """

    actions: np.ndarray
    tile_types: np.ndarray


def rule_std(prob_std: np.ndarray, outcomes: str = "intended") -> np.ndarray:
    """The std that the identifiability rule limits, per (tile type, action); (K, A).

    ``outcomes="intended"``: the std of ``p[k, a, a]``, the probability that action a has
    its intended outcome (what the capability map summarises); ``"all"``: the largest
    std over the five outcomes.  A std that was not computed (NaN) reads as infinite.
    """
    std = np.asarray(prob_std, dtype=np.float64)
    return rule_outcomes(np.where(np.isfinite(std), std, np.inf), outcomes)


COUNT_FLOOR_MIN = 1.0
""":func:`count_floor` bounds the pairs with at least this many expected transitions."""


def told_apart(mask: np.ndarray) -> np.ndarray:
    """(G, O) bool: the outcomes each transition group's cell change tells apart, given
    ``mask`` (G, O), the outcomes that explain it: those it alone explains or that do not
    explain it.  One that two outcomes explain (a bump into a wall: "right" and "stay" both
    leave the person in the cell) says nothing of how the two share their probability."""
    mask = np.asarray(mask, dtype=bool)
    return ~(mask & (mask.sum(axis=1, keepdims=True) > 1))


def count_floor(
    probs: np.ndarray, prob_std: np.ndarray, counts: np.ndarray, outcomes: str = "intended", apart: np.ndarray | None = None
) -> np.ndarray:
    """(K, A) variance factor >= 1 that makes each pair's claim no tighter than its own
    expected transitions allow: the std of each outcome the rule reads (:func:`rule_outcomes`)
    at least ``sqrt(q (1 - q) / (n + 1))``, that of a proportion from ``n`` transitions, at
    ``q = (n p + 1) / (n + 2)``, the estimate ``p`` with one success and one failure added
    (Laplace's rule of succession), for the pairs with ``counts >= COUNT_FLOOR_MIN`` (K, A)
    expected transitions.  ``n`` is ``apart`` (K, A, O) where given, the transitions that
    tell each outcome apart (:func:`told_apart`; :func:`~.latent.told_apart_counts`), else
    ``counts``.  ``q`` is ``p`` moved toward 1/2, so the bound is at least the plain
    ``p (1 - p) / (n + 1)`` everywhere and, unlike it, does not vanish as ``p`` reaches 0
    or 1: 7 transitions that all went as intended allow std 0.11 on the intended outcome,
    not 0 (a pair taken 7 times, intended 0.7, was claimed at 0.94 with std 0.085).

    Where the transitions are inferred (actions marginalised, cells uncertain), the Laplace
    curvature of the marginal likelihood at one labelling of them can be far tighter than
    the data support; the count bound is the evidence of the transitions themselves.  Where
    they are observed, the person's choices add information about a taken pair that holds
    only as far as the behaviour model does (beta, gamma, the reward; docs/model.md has a
    pair taken 3 times claimed at std 0.045, TV 0.42 off).  So every pair with transitions
    is bounded by its counts, and only pairs with none are informed by the person's choices
    alone, which no count bounds (an avoided pit): the checks at 0 and 1
    (:func:`~.ed.boundary_ambiguity`) bound those."""
    p = np.asarray(probs, dtype=np.float64)
    n = np.asarray(counts, dtype=np.float64)
    told = n[:, :, None] if apart is None else np.asarray(apart, dtype=np.float64)
    q = (told * p + 1.0) / (told + 2.0)
    floor = np.sqrt(q * (1.0 - q) / (told + 1.0))
    std = np.asarray(prob_std, dtype=np.float64)
    ratio = np.where(np.isfinite(std), floor / np.maximum(std, 1e-12), 1.0)
    factor = rule_outcomes(ratio, outcomes) ** 2
    return np.where(n >= COUNT_FLOOR_MIN, np.maximum(factor, 1.0), 1.0)


def rule_outcomes(values: np.ndarray, outcomes: str = "intended") -> np.ndarray:
    """Per (tile type, action), the value (K, A, O) -> (K, A) the rule reads: that of the
    intended outcome ``[k, a, a]`` (``outcomes="intended"``) or the largest over the five
    outcomes (``"all"``)."""
    if outcomes not in IDENTIFIABLE_OUTCOMES:
        raise ValueError(f"outcomes must be one of {', '.join(IDENTIFIABLE_OUTCOMES)}, got {outcomes!r}")
    values = np.asarray(values)
    if outcomes == "all":
        return np.asarray(values.max(axis=-1))
    a = np.arange(values.shape[1])
    return np.asarray(values[:, a, a])


AMBIGUITY_NATS = 1.92
"""Optima of J within this many nats of the best are ones the data do not tell apart (half
the 95 % chi-square quantile with one degree of freedom: a likelihood-ratio interval)."""


def ambiguity_gap(best: np.ndarray, alternatives: list[np.ndarray], outcomes: str = "intended") -> np.ndarray:
    """(K, A): the largest difference, over ``alternatives`` (optima of J the data do not
    tell from the best, within :data:`AMBIGUITY_NATS`), of the outcome probabilities that
    ``outcomes`` names (:func:`rule_outcomes`) from the best optimum ``best`` (K, A, O);
    0 where there is no alternative."""
    gap = np.zeros(best.shape[:2], dtype=np.float64)
    for other in alternatives:
        gap = np.maximum(gap, rule_outcomes(np.abs(np.asarray(other, dtype=np.float64) - best), outcomes))
    return gap


def ambiguous_pairs(best: np.ndarray, alternatives: list[np.ndarray], std_limit: float, outcomes: str = "intended") -> np.ndarray:
    """(K, A) bool: the (tile type, action) pairs whose outcome probabilities differ by more
    than ``2 * std_limit`` between the best optimum and one of ``alternatives``
    (:func:`ambiguity_gap`).

    The Laplace std is local: at an extreme probability of a weakly pinned tile type (one
    never entered, a few episodes in) it can be small while another optimum, as likely,
    puts the probability far away.  Such a pair is not identified, whatever its std.
    """
    return ambiguity_gap(best, alternatives, outcomes) > 2.0 * std_limit


def identifiability(
    action_share: np.ndarray,
    threshold: float,
    *,
    prob_std: np.ndarray | None = None,
    std_limit: float = 1.0,
    outcomes: str = "intended",
    limited_std: np.ndarray | None = None,
    ambiguous: np.ndarray | None = None,
) -> Identifiability:
    """The identifiability rule (module docstring).

    ``actions[k, a] = action_share[k, a] >= threshold`` (``threshold`` is
    ``EstimatorConfig.identifiable_share``; a NaN share, uncertainty not computed, is
    never identifiable) and, if ``std_limit < 1`` (``EstimatorConfig.identifiable_std``),
    ``rule_std(prob_std, outcomes)[k, a] <= std_limit`` (``prob_std`` (K, A, O),
    ``outcomes`` ``EstimatorConfig.identifiable_outcomes``; or that (K, A) std given
    directly as ``limited_std``; NaN fails), and not ``ambiguous[k, a]``
    (:func:`ambiguous_pairs`); ``tile_types[k] = all(actions[k, :N_MOVES])``.
    """
    share = np.asarray(action_share, dtype=np.float64)
    actions = np.isfinite(share) & (share >= threshold)
    if std_limit < 1.0 and (prob_std is not None or limited_std is not None):
        std = np.asarray(limited_std, dtype=np.float64) if limited_std is not None else rule_std(np.asarray(prob_std), outcomes)
        actions &= np.where(np.isfinite(std), std, np.inf) <= std_limit
    if ambiguous is not None:
        actions &= ~np.asarray(ambiguous, dtype=bool)
    return Identifiability(actions, np.asarray(actions[:, :N_MOVES].all(axis=1)))


def finite_difference_hessian(grad: Callable[[np.ndarray], np.ndarray], x: np.ndarray, *, step: float = 1e-4) -> np.ndarray:
    """Symmetrised central-difference Hessian of a function from its exact gradient."""
    n = x.size
    H = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = step
        H[:, i] = (grad(x + e) - grad(x - e)) / (2 * step)
    return 0.5 * (H + H.T)


def logit_hessian(
    grad: Callable[[np.ndarray], np.ndarray], theta: np.ndarray, *, step: float = 1e-5, g0: np.ndarray | None = None
) -> np.ndarray:
    """Symmetrised finite-difference Hessian in softmax logits ``theta`` (K, A, O).

    ``grad(theta)`` returns dJ/dtheta (K, A, O) and must be invariant to adding a
    constant to any row ``theta[k, a, :]`` (true of every J here: it depends on theta
    only through ``softmax(theta)``).  Column ``(k, a, o)`` for ``o < O - 1`` is the
    one-sided difference ``(grad(theta + h e) - grad(theta)) / h``; the last column of
    each row is ``-sum`` of the others, since ``H 1_{k,a} = 0``.  ``g0`` is
    ``grad(theta)`` if already known.  Returns (P, P), P = K * A * O.
    """
    K, A, O = theta.shape
    n = theta.size
    x = theta.reshape(-1)
    base = grad(theta).reshape(-1) if g0 is None else np.asarray(g0, dtype=np.float64).reshape(-1)
    H = np.zeros((n, n))
    for k in range(K):
        for a in range(A):
            row = (k * A + a) * O
            for o in range(O - 1):
                e = np.zeros(n)
                e[row + o] = step
                H[:, row + o] = (grad((x + e).reshape(theta.shape)).reshape(-1) - base) / step
            H[:, row + O - 1] = -H[:, row : row + O - 1].sum(axis=1)
    return 0.5 * (H + H.T)


def softmax_jacobians(probs: np.ndarray) -> np.ndarray:
    """``J[k, a] = diag(p[k, a]) - p[k, a] p[k, a]^T``; shape (K, A, O, O)."""
    eye = np.eye(probs.shape[-1])
    return probs[..., :, None] * eye - probs[..., :, None] * probs[..., None, :]


NEGATIVE_CURVATURE_RTOL = 1e-10
"""An eigenvalue of ``-d^2 J / d theta^2`` below ``-NEGATIVE_CURVATURE_RTOL * max |eigenvalue|``
is negative curvature (J does not curve down along it), not round-off."""


MAX_PROB_STD = 0.5
"""No probability has a larger standard deviation (all its mass at 0 and 1 alike): the
linearised Laplace std of a weakly informed probability, which can exceed it (a flat
direction in the logits mapped through the softmax Jacobian), is reported as this."""


def _covariance(neg_hessian: np.ndarray, Jp: np.ndarray, prior_strength: float) -> tuple[np.ndarray, np.ndarray]:
    """The logit covariance of the Laplace approximation and the extra probability variance
    of the directions along which it fails, (K, A, O).

    At a maximum of J the observed information is positive semi-definite (its null space is
    the logits' shift, which no probability sees).  Along an eigenvector v with negative
    eigenvalue (the fit stopped where J does not curve down) the Gaussian approximation does
    not hold, and the data pin nothing down there: v is given the curvature of the prior
    alone, ``c * sum_ka v_ka^T J_p v_ka`` (Dirichlet pseudo-counts c), so the probabilities it
    moves get the variance ``(J_p v)^2 / (c v^T J_p v)`` -- infinite without a prior --
    instead of a negative one that the clipping at 0 would turn into certainty.
    """
    K, A, O = Jp.shape[:3]
    w, vectors = np.linalg.eigh(0.5 * (neg_hessian + neg_hessian.T))
    scale = float(np.max(np.abs(w))) if w.size else 0.0
    keep = w > 1e-10 * scale
    cov = (vectors[:, keep] / w[keep]) @ vectors[:, keep].T
    extra = np.zeros((K, A, O))
    negative = w < -NEGATIVE_CURVATURE_RTOL * scale
    if negative.any():
        directions = vectors[:, negative].reshape(K, A, O, -1)
        moved = np.einsum("kaij,kajn->kain", Jp, directions)
        prior_curvature = prior_strength * np.einsum("kain,kain->n", directions, moved)
        with np.errstate(divide="ignore", invalid="ignore"):
            extra = np.where(moved**2 > 0, moved**2 / np.maximum(prior_curvature, 0.0), 0.0).sum(axis=3)
    return cov, extra


def laplace_uncertainty(neg_hessian: np.ndarray, probs: np.ndarray, prior: DirichletPrior) -> Uncertainty:
    """Posterior std of each probability and the information share per tile type.

    Args:
        neg_hessian: ``-d^2 J / d theta^2`` (P x P), P = K * A * O, including the prior.
        probs: (K, A, O) probabilities at the MAP.
        prior: the Dirichlet prior that is part of J.

    Returns:
        :class:`Uncertainty` ``(prob_std (K, A, O), information_share (K,), action_share (K, A))``.
    """
    K, A, O = probs.shape
    Jp = softmax_jacobians(probs)
    cov_theta, extra = _covariance(neg_hessian, Jp, prior.strength)
    blocks = cov_theta.reshape(K, A, O, K, A, O)
    var_post = np.zeros((K, A, O))
    for k in range(K):
        for a in range(A):
            cov_p = Jp[k, a] @ blocks[k, a, :, k, a, :] @ Jp[k, a].T
            var_post[k, a] = np.clip(np.diag(cov_p), 0.0, None)
    var_post = var_post + extra
    uninformed = ~np.isfinite(var_post).all(axis=2)
    if prior.strength > 0:
        var_prior = np.diagonal(Jp, axis1=-2, axis2=-1) / prior.strength
        with np.errstate(invalid="ignore"):
            share = 1.0 - var_post.sum(axis=(1, 2)) / np.maximum(var_prior.sum(axis=(1, 2)), 1e-300)
            action_share = 1.0 - var_post.sum(axis=2) / np.maximum(var_prior.sum(axis=2), 1e-300)
    else:
        info = np.abs(np.diagonal(neg_hessian)).reshape(K, A, O).sum(axis=2)
        action_share = ((info > 1e-9) & ~uninformed).astype(float)
        share = ((info.sum(axis=1) > 1e-9) & ~uninformed.any(axis=1)).astype(float)
    share, action_share = np.nan_to_num(share, nan=0.0, neginf=0.0), np.nan_to_num(action_share, nan=0.0, neginf=0.0)
    prob_std = np.minimum(np.sqrt(var_post), MAX_PROB_STD)
    return Uncertainty(prob_std, np.clip(share, 0.0, 1.0), np.clip(action_share, 0.0, 1.0))
