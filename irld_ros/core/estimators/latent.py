"""Pose-only transitions: the ED likelihood with the intended action marginalised.

A person tracker gives poses without the intended action (``a = -1``,
:data:`~irld_ros.core.demos.UNOBSERVED_ACTION`).  Such a transition enters the
likelihood (eq. 2.10) through its marginal

    P_theta(s' | s) = sum_a pi_theta(a | s) T_theta(s' | s, a),

so J(theta) = sum_obs [log pi(a|s) + log T(s'|s,a)] + sum_unobs log P(s'|s) + log p(theta).
Its exact gradient follows from Fisher's identity: with the posterior over the latent
action ``w[i, a] = pi(a|s_i) T(s'_i|s_i,a) / P(s'_i|s_i)``,

    d log P(s'|s) = sum_a w[a] (d log pi(a|s) + d log T(s'|s,a)),

i.e. at the current theta, the gradient of the action-observed likelihood with each
unobserved transition counted as w[a] of a transition with action a.  The pi part goes
through the soft Bellman fixed point by the same adjoint as ED
(:class:`~.objective.EDObjective`, with action counts ``N + N_hat``), the T part is the
direct softmax chain rule.  What becomes less identifiable: an action's outcome
distribution is learnt only through how likely the person was to take it, so actions a
policy rarely takes in a tile type (and outcomes two actions share) are informed less.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..demos import UNOBSERVED_ACTION, Transitions, check_transitions, in_map_states, observed_tile_types
from ..dynamics import LOG_FLOOR, outcome_probs
from ..gridworld import N_OUTCOMES, TileMap
from ..tasks import UNKNOWN_TASK
from .base import IRLDProblem, SufficientStats, group_transitions
from .candidates import CandidateEDObjective, CandidateStats
from .objective import EDObjective, ObjectiveValue
from .uncertainty import told_apart


@dataclass(frozen=True)
class LatentStats(SufficientStats):
    """:class:`~.base.SufficientStats` of the action-observed transitions, plus the
    unobserved ones grouped by (s, outcome mask).

    Attributes:
        latent_s: (G,) state of each unobserved group.
        latent_mask: (G, 5) which outcomes explain the group's (s -> s').
        latent_count: (G,) weighted number of transitions in the group.
    """

    latent_s: np.ndarray
    latent_mask: np.ndarray
    latent_count: np.ndarray

    @staticmethod
    def from_transitions(tile_map: TileMap, data: Transitions) -> LatentStats:
        """Validate demonstrations (unobserved actions allowed) and reduce them to counts
        (in the map's states, as :meth:`~.base.SufficientStats.from_transitions`)."""
        data = in_map_states(tile_map, data)
        mask = check_transitions(tile_map, data, allow_unobserved=True)
        seen = data.a != UNOBSERVED_ACTION
        part = Transitions(data.s[seen], data.a[seen], data.s_next[seen], data.episode[seen], data.weight[seen])
        counts, gk, ga, gmask, gcount = group_transitions(tile_map.tile_of_state[part.s], part, mask[seen], tile_map.n_states)
        bits = mask[~seen] @ (1 << np.arange(N_OUTCOMES))
        uniq, inverse = np.unique(data.s[~seen] * 32 + bits, return_inverse=True)
        count = np.bincount(inverse, weights=data.weight[~seen], minlength=uniq.size)
        ls, lbits = np.divmod(uniq, 32)
        lmask = ((lbits[:, None] >> np.arange(N_OUTCOMES)) & 1).astype(bool)
        keep = count > 0
        return LatentStats(
            action_counts=counts,
            group_k=gk,
            group_a=ga,
            group_mask=gmask,
            group_count=gcount,
            observed=observed_tile_types(tile_map, data) if tile_map.n_tile_types else np.zeros(0, bool),
            n_transitions=float(data.weight.sum()),
            latent_s=ls[keep],
            latent_mask=lmask[keep],
            latent_count=count[keep],
        )


def sufficient_stats(tile_map: TileMap, data: Transitions) -> SufficientStats:
    """:class:`~.candidates.CandidateStats` where some task is unknown, :class:`LatentStats`
    where some action is unobserved, else plain :class:`~.base.SufficientStats`."""
    if np.any(data.task <= UNKNOWN_TASK):  # a hidden goal: UNKNOWN_TASK or another candidate set's code
        return CandidateStats.from_transitions(tile_map, data)
    if np.any(data.a == UNOBSERVED_ACTION):
        return LatentStats.from_transitions(tile_map, data)
    return SufficientStats.from_transitions(tile_map, data)


def marginal_log_likelihood(
    pi: np.ndarray, probs: np.ndarray, tile: np.ndarray, stats: LatentStats
) -> tuple[float, np.ndarray, np.ndarray]:
    """``sum_g c_g log sum_a pi(a|s_g) T(s'_g|s_g, a)`` with what its gradient needs.

    Args:
        pi: (S, A) policy; probs: (K, A, O) outcome probabilities; tile: (S,) tile types.

    Returns:
        ``(value, N_hat (S, A), grad_T (K, A, O))``: the posterior action counts
        ``N_hat[s, a] = sum_{g: s_g = s} c_g w[g, a]`` (the pi part of the gradient is that
        of ``sum N_hat log pi`` at fixed w) and the direct gradient in the logits,
        ``sum_g c_g w[g, a] (mask_g p / q[g, a] - p)`` at (k_g, a).
    """
    S, A = pi.shape
    N_hat = np.zeros((S, A))
    grad = np.zeros_like(probs)
    if stats.latent_count.size == 0:
        return 0.0, N_hat, grad
    post = latent_posterior(pi, probs, tile, stats)
    value = float(np.sum(stats.latent_count * np.log(post.P)))
    np.add.at(N_hat, stats.latent_s, post.cw)
    # d log q / d theta_o = mask_o p_o / q - p_o  (softmax chain rule), weighted by c w
    p = probs[post.k]
    g = post.cw[:, :, None] * (stats.latent_mask[:, None, :] * p / np.maximum(post.q, LOG_FLOOR)[:, :, None] - p)
    np.add.at(grad, post.k, g)
    return value, N_hat, grad


class LatentPosterior(NamedTuple):
    """The unobserved groups under (pi, probs): tile type ``k`` (G,), ``q[g, a] =
    T(s'_g|s_g, a)`` (G, A), the marginal ``P[g] = sum_a pi(a|s_g) q[g, a]`` (G,, floored)
    and the posterior action counts ``cw[g, a] = c_g w[g, a]`` (G, A)."""

    k: np.ndarray
    q: np.ndarray
    P: np.ndarray
    cw: np.ndarray


def latent_posterior(pi: np.ndarray, probs: np.ndarray, tile: np.ndarray, stats: LatentStats) -> LatentPosterior:
    """:class:`LatentPosterior` of ``stats``' unobserved groups (module docstring)."""
    s, mask, c = stats.latent_s, stats.latent_mask, stats.latent_count
    k = tile[s]
    q = np.sum(probs[k] * mask[:, None, :], axis=2)  # T(s'|s, a), (G, A)
    joint = pi[s] * q
    P = np.maximum(joint.sum(axis=1), LOG_FLOOR)
    return LatentPosterior(k, q, P, c[:, None] * joint / P[:, None])


def expected_counts(problem: IRLDProblem, stats: LatentStats, probs: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """(K, A) transitions per (tile type, action) at ``probs`` and ``pi``: the observed ones
    and each unobserved one split over its actions by their posterior ``w[g, a]`` (module docstring)."""
    counts = np.zeros((problem.tile_map.n_tile_types, N_OUTCOMES))
    np.add.at(counts, (stats.group_k, stats.group_a), stats.group_count)
    _, N_hat, _ = marginal_log_likelihood(pi, probs, problem.tile, stats)
    np.add.at(counts, problem.tile, N_hat)
    return counts


def told_apart_counts(problem: IRLDProblem, stats: SufficientStats) -> np.ndarray:
    """(K, A, O) weighted number of transitions with the action observed that tell outcome o
    of (tile type, action) apart (:func:`~.uncertainty.told_apart`)."""
    counts = np.zeros((problem.tile_map.n_tile_types, N_OUTCOMES, N_OUTCOMES))
    np.add.at(counts, (stats.group_k, stats.group_a), stats.group_count[:, None] * told_apart(stats.group_mask))
    return counts


def expected_told_apart(problem: IRLDProblem, stats: LatentStats, probs: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """(K, A, O) :func:`told_apart_counts` with each unobserved transition split over its
    actions by their posterior ``w[g, a]``, as in :func:`expected_counts`."""
    counts = told_apart_counts(problem, stats)
    if stats.latent_count.size:
        post = latent_posterior(pi, probs, problem.tile, stats)
        np.add.at(counts, post.k, post.cw[:, :, None] * told_apart(stats.latent_mask)[:, None, :])
    return counts


class LatentEDObjective(EDObjective):
    """J(theta) of :class:`~.objective.EDObjective` with unobserved actions marginalised
    (module docstring); the same warm starts, Laplace Hessian and beta gradient.

    An evaluation with gradient solves the soft Bellman equation for pi, takes the
    posterior action counts at that pi, and evaluates the ED objective with the action
    counts ``N + N_hat`` from the converged warm start (a second solve that starts at its
    fixed point), so its adjoint gives the exact gradient of the marginal likelihood.
    """

    def __init__(
        self,
        problem: IRLDProblem,
        stats: LatentStats,
        *,
        Q0: np.ndarray | None = None,
        Q0_beta: float | None = None,
        V0: np.ndarray | None = None,
    ) -> None:
        super().__init__(problem, stats, Q0=Q0, Q0_beta=Q0_beta, V0=V0)
        self.latent = stats

    def __call__(self, theta: np.ndarray, R: np.ndarray | None = None, *, need_grad: bool = True, **options: Any) -> ObjectiveValue:
        """J and (with ``need_grad``) its exact gradient; the options are :meth:`EDObjective.__call__`'s."""
        self._set_counts(None)
        first = super().__call__(theta, R, need_grad=False, **options)
        probs = outcome_probs(theta)
        value, N_hat, grad_T = marginal_log_likelihood(first.vi.pi, probs, self.problem.tile, self.latent)
        out = first
        if need_grad:
            # the marginal likelihood counts log P(s'|s) for the N_hat log pi the ED value counted
            out = self._with_posterior_counts(theta, R, N_hat, options, first)
            out.grad_theta = out.grad_theta + grad_T
        out.terms["transition"] += value
        out.terms["total"] = out.terms["action"] + out.terms["transition"] + out.terms["prior"]
        out.value = out.terms["total"]
        return out


def make_objective(
    problem: IRLDProblem,
    stats: SufficientStats,
    *,
    Q0: np.ndarray | None = None,
    Q0_beta: float | None = None,
    V0: np.ndarray | None = None,
) -> EDObjective:
    """The ED objective of ``stats``: marginalising unknown tasks or unobserved actions where there
    are any; ``Q0`` (solved at ``Q0_beta``, the configured beta if None; ``V0`` its soft value,
    if known) warm-starts its solves."""
    if isinstance(stats, CandidateStats):
        return CandidateEDObjective(problem, stats, Q0=Q0, Q0_beta=Q0_beta, V0=V0)
    if isinstance(stats, LatentStats):
        return LatentEDObjective(problem, stats, Q0=Q0, Q0_beta=Q0_beta, V0=V0)
    return EDObjective(problem, stats, Q0=Q0, Q0_beta=Q0_beta, V0=V0)
