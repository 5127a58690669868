"""Goals known only as candidates: the ED likelihood with each episode's task marginalised.

A robot often knows the destinations (rooms, stations, the dock) but not which one an
episode is for.  An episode whose task is :data:`~irld_ros.core.tasks.UNKNOWN_TASK`
enters the likelihood (eq. 2.10) through its marginal over the T candidate tasks of a
:class:`~irld_ros.core.tasks.TaskUnionMap`, with a uniform prior rho_g = 1 / T (or, on a
map with ``candidate_sets``, uniform over the set its task code names, zero elsewhere):

    log p(e) = sum_{i in e} log T_theta(s'_i | s_i, a_i)
             + log sum_g rho_g exp(A_{e,g}),   A_{e,g} = sum_{i in e} log pi_theta^{R_g}(a_i | s_i),

the transition terms being task-free.  Its exact gradient follows from Fisher's
identity: with the posterior ``W[e, g] = rho_g exp(A_{e,g}) / sum_h rho_h exp(A_{e,h})``,

    d log p(e) = sum_{i in e} d log T(s'_i | s_i, a_i) + sum_g W[e, g] d A_{e,g},

i.e. at the current theta, the gradient of the known-task likelihood with each step of
episode e counted as W[e, g] of a step in task g's copy.  That goes through the soft
Bellman fixed point by the same adjoint as ED (:class:`~.objective.EDObjective` with the
action counts ``N + N_hat``), as :class:`~.latent.LatentEDObjective` does for a latent
action.  :func:`goal_posterior` is W at an estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import logsumexp

from ..demos import UNOBSERVED_ACTION, Transitions, check_transitions, in_map_states, observed_tile_types
from ..errors import DemonstrationError
from ..gridworld import N_ACTIONS, TileMap
from ..tasks import UNKNOWN_TASK, TaskUnionMap
from .base import Estimate, IRLDProblem, SufficientStats, group_transitions
from .objective import EDObjective, ObjectiveValue


@dataclass(frozen=True)
class CandidateStats(SufficientStats):
    """:class:`~.base.SufficientStats` of the known-task transitions (action counts in
    the union's states) and of every transition's outcome (task-free), plus the steps
    of the episodes whose task is unknown.

    Attributes:
        hidden_s, hidden_a, hidden_w: (M,) cell state, action and weight of each such step.
        hidden_episode: (M,) index 0..E-1 of its episode; episode_ids: (E,) their episode ids.
        n_tasks: T candidates; n_cells: S states of one copy.
        log_prior: (E, T) log rho of each episode's tasks: uniform over its candidate set
            (:attr:`~irld_ros.core.tasks.TaskUnionMap.candidate_sets`), -inf elsewhere.
    """

    hidden_s: np.ndarray
    hidden_a: np.ndarray
    hidden_w: np.ndarray
    hidden_episode: np.ndarray
    episode_ids: np.ndarray
    n_tasks: int
    n_cells: int
    log_prior: np.ndarray

    @staticmethod
    def from_transitions(tile_map: TileMap, data: Transitions) -> CandidateStats:
        """Validate demonstrations and reduce them (module docstring).

        Raises:
            DemonstrationError: an unknown task on a map without candidate tasks, an
                unknown task and an unobserved action in one transition, or an episode
                whose task is unknown in some steps only.
        """
        hidden = data.task <= UNKNOWN_TASK
        if not isinstance(tile_map, TaskUnionMap):
            i = int(np.flatnonzero(hidden)[0])
            raise DemonstrationError(f"transition {i}: the task is unknown ({int(data.task[i])}) but the map has no candidate tasks")
        both = np.flatnonzero(hidden & (data.a == UNOBSERVED_ACTION))
        if both.size:
            raise DemonstrationError(f"transition {int(both[0])}: the task is unknown, so the action must be observed")
        mixed = np.intersect1d(data.episode[hidden], data.episode[~hidden])
        if mixed.size:
            raise DemonstrationError(f"episode {int(mixed[0])}: the task is unknown in some of its steps only")
        task = np.where(hidden, 0, data.task)  # the outcome of a step does not depend on its task
        union = in_map_states(tile_map, Transitions(data.s, data.a, data.s_next, data.episode, data.weight, task))
        mask = check_transitions(tile_map, union)
        seen = ~hidden
        part = Transitions(union.s[seen], union.a[seen], union.s_next[seen], union.episode[seen], union.weight[seen])
        counts, *_ = group_transitions(tile_map.tile_of_state[part.s], part, mask[seen], tile_map.n_states)
        _, gk, ga, gmask, gcount = group_transitions(tile_map.tile_of_state[union.s], union, mask, tile_map.n_states)
        ids, inverse = np.unique(data.episode[hidden], return_inverse=True)
        log_prior = candidate_log_prior(tile_map, data.episode[hidden], data.task[hidden], ids)
        return CandidateStats(
            action_counts=counts,
            group_k=gk,
            group_a=ga,
            group_mask=gmask,
            group_count=gcount,
            observed=observed_tile_types(tile_map, union) if tile_map.n_tile_types else np.zeros(0, bool),
            n_transitions=float(data.weight.sum()),
            hidden_s=data.s[hidden],
            hidden_a=data.a[hidden],
            hidden_w=data.weight[hidden],
            hidden_episode=inverse.reshape(-1),
            episode_ids=ids,
            n_tasks=tile_map.n_tasks,
            n_cells=tile_map.cells,
            log_prior=log_prior,
        )


def candidate_log_prior(tile_map: TaskUnionMap, episode: np.ndarray, task: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(E, T) log rho of the hidden-goal episodes ``ids``: uniform over the candidate set
    their task code names (:func:`~irld_ros.core.tasks.candidate_task`), every task for
    :data:`~irld_ros.core.tasks.UNKNOWN_TASK` on a map without sets.

    Raises:
        DemonstrationError: an episode with two task codes, or a code naming no candidate set.
    """
    T = tile_map.n_tasks
    sets = tile_map.candidate_sets or (tuple(range(T)),)
    out = np.full((ids.size, T), -np.inf)
    for e, episode_id in enumerate(ids):
        codes = np.unique(task[episode == episode_id])
        k = -1 - int(codes[0])
        if codes.size > 1 or k >= len(sets):
            raise DemonstrationError(
                f"episode {int(episode_id)}: task code(s) {codes.tolist()} name no one candidate set of the {len(sets)}"
            )
        out[e, list(sets[k])] = -np.log(len(sets[k]))
    return out


def episode_task_log_likelihoods(pi: np.ndarray, stats: CandidateStats) -> np.ndarray:
    """``A[e, g] = sum_{i in e} w_i log pi_g(a_i | s_i)`` of the unknown-task episodes,
    ``pi`` the union's policy (T * S, A); (E, T)."""
    rows = stats.hidden_s[:, None] + stats.n_cells * np.arange(stats.n_tasks)[None]  # (M, T)
    logp = np.log(np.maximum(pi[rows, stats.hidden_a[:, None]], 1e-300)) * stats.hidden_w[:, None]
    A = np.zeros((stats.episode_ids.size, stats.n_tasks))
    np.add.at(A, stats.hidden_episode, logp)
    return A


def task_marginal(pi: np.ndarray, stats: CandidateStats) -> tuple[float, np.ndarray, np.ndarray]:
    """``sum_e log sum_g rho_g exp(A[e, g])`` (rho uniform over each episode's candidates), the posterior ``W`` (E, T) and
    the posterior action counts ``N_hat`` (T * S, A): each step of episode e counted as
    ``W[e, g]`` of a step in copy g (module docstring)."""
    A = episode_task_log_likelihoods(pi, stats) + stats.log_prior
    lse = logsumexp(A, axis=1)
    W = np.exp(A - lse[:, None])
    N_hat = np.zeros(pi.shape)
    rows = stats.hidden_s[:, None] + stats.n_cells * np.arange(stats.n_tasks)[None]
    np.add.at(N_hat, (rows, np.repeat(stats.hidden_a[:, None], stats.n_tasks, axis=1)), W[stats.hidden_episode] * stats.hidden_w[:, None])
    return float(lse.sum()), W, N_hat


class CandidateEDObjective(EDObjective):
    """J(theta) of :class:`~.objective.EDObjective` with the unknown tasks marginalised
    (module docstring); the same warm starts, Laplace Hessian (finite differences of this
    exact gradient) and beta gradient.

    An evaluation solves the soft Bellman equation of all candidates at once (the union
    kernel), takes the task posterior at that pi, and with ``need_grad`` evaluates the ED
    objective with the action counts ``N + N_hat`` from the converged warm start.
    """

    def __init__(
        self,
        problem: IRLDProblem,
        stats: CandidateStats,
        *,
        Q0: np.ndarray | None = None,
        Q0_beta: float | None = None,
        V0: np.ndarray | None = None,
    ) -> None:
        super().__init__(problem, stats, Q0=Q0, Q0_beta=Q0_beta, V0=V0)
        self.candidates = stats

    def __call__(self, theta: np.ndarray, R: np.ndarray | None = None, *, need_grad: bool = True, **options: Any) -> ObjectiveValue:
        """J and (with ``need_grad``) its exact gradient; the options are :meth:`EDObjective.__call__`'s."""
        self._set_counts(None)
        first = super().__call__(theta, R, need_grad=False, **options)
        value, _, N_hat = task_marginal(first.vi.pi, self.candidates)
        # the marginal likelihood counts log sum_g rho_g exp(A) for the N_hat log pi the ED value counted
        out = self._with_posterior_counts(theta, R, N_hat, options, first) if need_grad else first
        out.terms["action"] += value
        out.terms["total"] = out.terms["action"] + out.terms["transition"] + out.terms["prior"]
        out.value = out.terms["total"]
        return out


def goal_posterior(tile_map: TaskUnionMap, data: Transitions, estimate: Estimate) -> tuple[np.ndarray, np.ndarray]:
    """The posterior over the candidate tasks of each unknown-task episode at an estimate
    (its policy ``pi``, (T * S, A)); ``(episode_ids (E,), W (E, T))``."""
    stats = CandidateStats.from_transitions(tile_map, data)
    if np.shape(estimate.pi) != (tile_map.n_states, N_ACTIONS):
        raise DemonstrationError(
            f"the estimate's policy has shape {np.shape(estimate.pi)}, not ({tile_map.n_states}, {N_ACTIONS}) of the map"
        )
    _, W, _ = task_marginal(np.asarray(estimate.pi), stats)
    return stats.episode_ids, W
