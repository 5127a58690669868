"""Per-state demonstration statistics and likelihood terms shared by the neural methods.

The tabular :class:`~irld_ros.core.estimators.base.SufficientStats` groups transitions
by tile type; a network gives every *state* its own outcome distribution, so the
neural methods group by state instead:

    L_T = - sum_g n_g log sum_{o in mask_g} P[s_g, a_g, o]           (eq. 3.6)
    L_pi = - sum_{s,a} N[s, a] log pi(a | s)                          (eq. 3.7)

and the Dirichlet prior is spread over the states of each tile type,

    log p(P) = sum_s (c / n_{tile(s)}) sum_{a,o} mean[tile(s), a, o] log P[s, a, o],

so that, when all states of a tile type agree, it is exactly the tabular prior of
:class:`~irld_ros.core.dynamics.DirichletPrior` (c pseudo-counts per tile type and action).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ...demos import Transitions, check_transitions
from ...dynamics import LOG_FLOOR
from ...gridworld import TileMap
from ..base import IRLDProblem, group_transitions


@dataclass(frozen=True)
class StateGroups:
    """Transitions grouped by (state, action, outcome mask).

    Attributes:
        s, a: (G,) state and action of each group; mask: (G, 5) outcomes that explain
        its s -> s'; count: (G,) weighted number of transitions.
        action_counts: ``N[s, a]`` (S, 5).  n_transitions: total weight.
    """

    s: np.ndarray
    a: np.ndarray
    mask: np.ndarray
    count: np.ndarray
    action_counts: np.ndarray
    n_transitions: float

    @staticmethod
    def from_transitions(tile_map: TileMap, data: Transitions) -> StateGroups:
        """Validate demonstrations (one clear error) and group them by state."""
        mask = check_transitions(tile_map, data)
        counts, gs, ga, gmask, gcount = group_transitions(data.s, data, mask, tile_map.n_states)
        return StateGroups(gs, ga, gmask, gcount, counts, float(data.weight.sum()))


def prior_state_weights(problem: IRLDProblem) -> np.ndarray:
    """``c / n_{tile(s)}`` per state: the tabular prior strength spread over a tile type's states."""
    tile = problem.tile
    n_per_tile = np.bincount(tile, minlength=problem.tile_map.n_tile_types).astype(np.float64)
    return problem.prior.strength / np.maximum(n_per_tile[tile], 1.0)


def transition_log_likelihood_t(P: torch.Tensor, groups: StateGroups) -> torch.Tensor:
    """``-L_T`` (eq. 3.6) of per-state outcome probabilities ``P`` (S, 5, 5), differentiable."""
    if groups.count.size == 0:
        return P.sum() * 0.0
    s = torch.as_tensor(groups.s, device=P.device)
    a = torch.as_tensor(groups.a, device=P.device)
    mask = torch.as_tensor(groups.mask, dtype=P.dtype, device=P.device)
    n = torch.as_tensor(groups.count, dtype=P.dtype, device=P.device)
    q = (P[s, a] * mask).sum(dim=1)
    return (n * torch.log(q.clamp_min(LOG_FLOOR))).sum()


def prior_log_prob_t(P: torch.Tensor, problem: IRLDProblem, weights: np.ndarray) -> torch.Tensor:
    """Per-state Dirichlet log prior (module docstring) of ``P`` (S, 5, 5), differentiable."""
    mean = torch.as_tensor(problem.prior.mean[problem.tile], dtype=P.dtype, device=P.device)
    w = torch.as_tensor(weights, dtype=P.dtype, device=P.device)
    return (w[:, None, None] * mean * torch.log(P.clamp_min(LOG_FLOOR))).sum()


def per_state_log_likelihood_np(P: np.ndarray, groups: StateGroups) -> tuple[float, np.ndarray]:
    """``-L_T`` of ``P`` (S, 5, 5) and its gradient in the per-state *logits* (S, 5, 5)."""
    grad = np.zeros_like(P)
    if groups.count.size == 0:
        return 0.0, grad
    p = P[groups.s, groups.a]
    q = np.sum(p * groups.mask, axis=1)
    value = float(np.sum(groups.count * np.log(np.maximum(q, LOG_FLOOR))))
    g = groups.count[:, None] * (groups.mask * p / np.maximum(q, LOG_FLOOR)[:, None] - p)
    np.add.at(grad, (groups.s, groups.a), g)
    return value, grad
