"""Partial pooling across the moves of a tile type, in the relative-outcome frame.

An action the person never takes on a tile type has no transition likelihood; the
action likelihood alone then pushes it to whatever makes the person's choices most
rational, typically "useless" (every outcome stays), at no cost.  The pooling prior lets
such an action borrow from the tile type's other moves while leaving it free to differ
where the data say so (a person with a bad side).

In the relative frame an outcome of move a is named by where it goes relative to a:
``r = 0`` intended, ``1`` the clockwise perpendicular, ``2`` back, ``3`` the
anticlockwise perpendicular, ``4`` stay (``RELATIVE[a, r]`` is the absolute outcome).
With ``psi[k, a, r]`` the centred logits of move a of tile type k in that frame (the
softmax's shift removed) and ``psi_bar[k, r]`` their mean over the four moves,

    log p_pool(theta) = -(lambda / 2) * sum_{k, a < 4, r} (psi[k, a, r] - psi_bar[k, r])^2

a Gaussian hierarchical prior with precision ``lambda`` (``EstimatorConfig.pooling_strength``)
around the tile type's own mean move, whose mean is left free (flat hyperprior).  Stay
is not pooled: it never moves.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ..gridworld import N_OUTCOMES

if TYPE_CHECKING:
    from ..dynamics import DirichletPrior

N_MOVES = 4
RELATIVE: np.ndarray = np.array([[a, (a + 1) % 4, (a + 2) % 4, (a + 3) % 4, 4] for a in range(N_MOVES)], dtype=np.int64)
"""``RELATIVE[a, r]`` = the absolute outcome of relative outcome r of move a; (4, 5)."""


def pooling_log_prior_per_type(theta: np.ndarray, strength: float) -> np.ndarray:
    """``log p_pool`` (module docstring) of each tile type's moves alone; (K,)."""
    if strength <= 0:
        return np.zeros(theta.shape[0])
    phi = np.take_along_axis(theta[:, :N_MOVES, :], RELATIVE[None], axis=2)
    psi = phi - phi.mean(axis=2, keepdims=True)
    d = psi - psi.mean(axis=1, keepdims=True)
    return np.asarray(-0.5 * strength * np.sum(d * d, axis=(1, 2)))


def pooling_log_prior(theta: np.ndarray, strength: float) -> tuple[float, np.ndarray]:
    """``log p_pool(theta)`` (module docstring) and its gradient in ``theta`` (K, 5, 5)."""
    grad = np.zeros_like(theta, dtype=np.float64)
    if strength <= 0:
        return 0.0, grad
    phi = np.take_along_axis(theta[:, :N_MOVES, :], RELATIVE[None], axis=2)  # (K, 4, 5) relative frame
    psi = phi - phi.mean(axis=2, keepdims=True)
    d = psi - psi.mean(axis=1, keepdims=True)
    value = -0.5 * strength * float(np.sum(d * d))
    # d/dpsi = -lambda d (the mean's share cancels since sum_a d = 0); centring is a projection
    g_psi = -strength * d
    g_phi = g_psi - g_psi.mean(axis=2, keepdims=True)
    moves = grad[:, :N_MOVES, :]
    np.put_along_axis(moves, np.broadcast_to(RELATIVE[None], g_phi.shape), g_phi, axis=2)
    grad[:, :N_MOVES, :] = moves
    assert grad.shape[-1] == N_OUTCOMES
    return value, grad


@lru_cache(maxsize=1)
def pooling_hessian_block() -> np.ndarray:
    """``d^2 log p_pool / d theta[k]^2`` (25, 25) of one tile type at strength 1.

    The prior is quadratic, so its Hessian is this constant block times the strength, the
    same for every tile type and none between them; its columns are the gradient of
    :func:`pooling_log_prior` at the unit logits (the gradient is linear and 0 at 0).
    """
    m = N_OUTCOMES * N_OUTCOMES
    block = np.empty((m, m))
    for j in range(m):
        e = np.zeros((1, N_OUTCOMES, N_OUTCOMES))
        e.reshape(-1)[j] = 1.0
        block[:, j] = pooling_log_prior(e, 1.0)[1].reshape(-1)
    block.setflags(write=False)
    return block


def pooling_floor(
    neg_hessian: np.ndarray | None,
    probs: np.ndarray,
    prob_std: np.ndarray,
    counts: np.ndarray,
    strength: float,
    prior: DirichletPrior,
    rule: str = "intended",
) -> np.ndarray:
    """(K, A) variance factor >= 1 that makes the claim on an *untaken* move (none of its own
    transitions, ``counts < 1``, on a tile type with some) no tighter than the evidence
    without this prior allows: the std the rule reads (``rule``,
    :func:`~.uncertainty.rule_outcomes`) at least that of the Laplace posterior of
    ``neg_hessian - strength * (the pooling block of every tile type)``.

    Pooling lets an untaken move borrow the tile type's other moves; that is an assumption
    about the person (their moves alike), not evidence, and the person with a bad side is
    the one it is wrong for.  What the person's own choices say about the move (never
    pressing it where it would help) stays: that is the data's part of the information.
    A tile type with no transitions at all (an avoided one) is left to the checks at 0 and 1:
    there the behaviour informs the type as a whole, and pooling spreads it over its moves."""
    from .uncertainty import laplace_uncertainty, rule_outcomes

    K, A, O = probs.shape
    n = np.asarray(counts, dtype=np.float64)
    untaken = (n < 1.0) & (n.sum(axis=1, keepdims=True) >= 1.0)
    untaken[:, N_MOVES:] = False
    factor = np.ones((K, A))
    if neg_hessian is None or strength <= 0 or not untaken.any() or np.shape(neg_hessian) != (K * A * O, K * A * O):
        return factor  # no information computed (uncertainty: none): nothing to bound
    H = np.array(neg_hessian, dtype=np.float64, copy=True)
    m = A * O
    for k in range(K):
        H[k * m : (k + 1) * m, k * m : (k + 1) * m] += strength * pooling_hessian_block()  # the block is d^2 log p_pool, <= 0
    unpooled = laplace_uncertainty(H, probs, prior).prob_std
    std = rule_outcomes(np.asarray(prob_std, dtype=np.float64), rule)
    ratio = rule_outcomes(unpooled, rule) / np.maximum(std, 1e-12)
    return np.where(untaken, np.maximum(ratio**2, 1.0), 1.0)
