"""The one estimator interface: ``fit(problem, data, warm_start) -> Estimate``.

The ROS node, ``irld-ros estimate`` and the experiments all call this one ``fit``.

An :class:`IRLDProblem` is what the observer knows: the map (tile types, known reward
per cell), the Boltzmann model of the person (beta, gamma, backup) and the prior on
the dynamics.  :class:`SufficientStats` is everything the likelihood (eq. 2.10) needs
from the demonstrations.  An :class:`Estimate` carries the parameters, the induced
Q / V / pi, each log-likelihood term, uncertainty and identifiability.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from ..config import EstimatorConfig
from ..demos import Transitions, check_transitions, in_map_states, observed_tile_types
from ..dynamics import DirichletPrior, logits_from_probs, make_prior, outcome_probs, state_outcome_probs
from ..errors import ParameterError
from ..gridworld import ACTIONS, N_ACTIONS, N_OUTCOMES, TileMap
from ..planning import SoftVIResult, check_backup, check_beta_gamma, soft_value_iteration
from ..tasks import successor_table
from .uncertainty import MAX_PROB_STD, Uncertainty, identifiability


@dataclass(frozen=True)
class IRLDProblem:
    """What the observer knows (thesis 2.2: M / T, with the reward known).

    Attributes:
        tile_map: the grid, tile types and known reward R(s).
        config: the estimator settings (beta, gamma, backup, prior, ...).
        prior: Dirichlet prior on the outcome probabilities.
        succ: ``succ[s, o]`` successor table (S, 5).
        transitions_inferred: the transitions are inferred (:meth:`with_transitions_inferred`).
    """

    tile_map: TileMap
    config: EstimatorConfig
    prior: DirichletPrior
    succ: np.ndarray
    transitions_inferred: bool = False

    @staticmethod
    def create(tile_map: TileMap, config: EstimatorConfig | None = None) -> IRLDProblem:
        """Validate the settings and build the problem for a map."""
        config = (config or EstimatorConfig()).validate()
        check_beta_gamma(config.beta, config.gamma)
        check_backup(config.backup)
        prior = make_prior(tile_map.n_tile_types, kind=config.prior_kind, strength=config.prior_strength, slip=config.prior_slip)
        return IRLDProblem(tile_map, config, prior, successor_table(tile_map))

    def with_transitions_inferred(self) -> IRLDProblem:
        """This problem for transitions that are inferred, not seen (the actions or the cells
        latent: pose-only, noisy poses): the discount held at the configured gamma
        (``estimate_gamma`` off; docs/model.md, "Discount: gamma estimated") and
        :attr:`transitions_inferred` set, so ED profiles its checks at 0 and 1
        (:func:`~.ed.boundary_ambiguity`)."""
        config = self.config.with_updates(estimate_gamma=False) if self.config.estimate_gamma else self.config
        return replace(type(self).create(self.tile_map, config), transitions_inferred=True)

    @property
    def R(self) -> np.ndarray:
        """Known reward per state (S,)."""
        return self.tile_map.reward_of_state

    @property
    def tile(self) -> np.ndarray:
        """Tile type of each state (S,)."""
        return self.tile_map.tile_of_state

    def solve(self, probs: np.ndarray, *, R: np.ndarray | None = None, Q0: np.ndarray | None = None) -> SoftVIResult:
        """Soft value iteration under outcome probabilities ``probs`` (K, 5, 5), from ``Q0`` when
        it has this problem's states (a warm start from a map with other tasks starts cold)."""
        c = self.config
        if Q0 is not None and np.shape(Q0) != (self.tile_map.n_states, N_ACTIONS):
            Q0 = None
        return soft_value_iteration(
            self.R if R is None else R,
            state_outcome_probs(probs, self.tile),
            self.succ,
            beta=c.beta,
            gamma=c.gamma,
            backup=c.backup,
            tol=c.vi_tol,
            Q0=Q0,
            kernels=c.kernels,
        )


def group_transitions(unit: np.ndarray, data: Transitions, mask: np.ndarray, n_states: int) -> tuple[np.ndarray, ...]:
    """Reduce validated transitions to weighted counts (shared by the tabular and neural likelihoods).

    Transitions are grouped by ``(unit, action, outcome mask)``, where ``unit`` is the
    tile type (tabular) or the state (neural) of each transition's s.

    Returns:
        ``(action_counts (S, 5), group_unit, group_a, group_mask (G, 5), group_count)``,
        groups of zero weight left out.
    """
    w = data.weight
    counts = np.bincount(data.s * N_ACTIONS + data.a, weights=w, minlength=n_states * N_ACTIONS).reshape(n_states, N_ACTIONS)
    bits = mask @ (1 << np.arange(N_OUTCOMES))
    key = (unit * N_ACTIONS + data.a) * 32 + bits
    uniq, inverse = np.unique(key, return_inverse=True)
    group_count = np.bincount(inverse, weights=w, minlength=uniq.size)
    ua, gbits = np.divmod(uniq, 32)
    gu, ga = np.divmod(ua, N_ACTIONS)
    gmask = ((gbits[:, None] >> np.arange(N_OUTCOMES)) & 1).astype(bool)
    keep = group_count > 0
    return counts, gu[keep], ga[keep], gmask[keep], group_count[keep]


@dataclass(frozen=True)
class SufficientStats:
    """Sufficient statistics of demonstrations for eq. 2.10.

    Attributes:
        action_counts: ``N[s, a]`` weighted count of action a taken in s; (S, 5).
        group_k, group_a: (G,) tile type and action of each transition group.
        group_mask: (G, 5) which outcomes explain the group's (s -> s').
        group_count: (G,) weighted number of transitions in the group.
        observed: (K,) tile types that appear in the demonstrations' states.
        n_transitions: total weight.
    """

    action_counts: np.ndarray
    group_k: np.ndarray
    group_a: np.ndarray
    group_mask: np.ndarray
    group_count: np.ndarray
    observed: np.ndarray
    n_transitions: float

    @staticmethod
    def from_transitions(tile_map: TileMap, data: Transitions) -> SufficientStats:
        """Validate demonstrations and reduce them to counts (in the map's states: a
        :class:`~irld_ros.core.tasks.TaskUnionMap` counts each task in its own copy)."""
        data = in_map_states(tile_map, data)
        mask = check_transitions(tile_map, data)
        counts, gk, ga, gmask, gcount = group_transitions(tile_map.tile_of_state[data.s], data, mask, tile_map.n_states)
        return SufficientStats(
            action_counts=counts,
            group_k=gk,
            group_a=ga,
            group_mask=gmask,
            group_count=gcount,
            observed=observed_tile_types(tile_map, data) if tile_map.n_tile_types else np.zeros(0, bool),
            n_transitions=float(data.weight.sum()),
        )


@dataclass
class Estimate:
    """The result of :meth:`Estimator.fit`.

    Attributes:
        method: estimator name.
        tile_names: names of the K tile types.
        theta: (K, 5, 5) outcome logits; probs: (K, 5, 5) ``softmax(theta)``.
        prob_std: (K, 5, 5) posterior standard deviation of each probability (NaN if
            uncertainty was not computed).
        information_share: (K,) share of each tile type's posterior information that
            comes from the data (0 = prior only, 1 = data only).
        identifiable: (K,) the data inform every move of this tile type
            (:func:`~.uncertainty.identifiability`).
        reward: (S,) reward used (known, or estimated by SERD).
        Q: (S, 5), V: (S,), pi: (S, 5) induced by the estimate (eq. 2.8, 2.1).
        log_likelihood: {"action", "transition", "prior", "total"} in nats.
        iterations: optimiser iterations; converged: optimiser success flag.
        wall_time_s: seconds spent in fit; message: optimiser message.
        extra: method-specific state (e.g. warm-start data, network weights).
        action_information_share: (K, A) information share per (tile type, action).
        action_identifiable: (K, A) the data inform (tile type, action).  An Estimate
            built without these two (None) gives every action its tile type's share and flag.
        beta: the rationality coefficient of the fit (estimated with ``estimate_beta``,
            else the configured one); beta_std: Laplace standard deviation of the
            estimated beta (NaN where beta was given, or not computed).
        gamma, gamma_std: the same of the discount (``estimate_gamma``).
    """

    method: str
    tile_names: tuple[str, ...]
    theta: np.ndarray
    probs: np.ndarray
    prob_std: np.ndarray
    information_share: np.ndarray
    identifiable: np.ndarray
    reward: np.ndarray
    Q: np.ndarray
    V: np.ndarray
    pi: np.ndarray
    log_likelihood: dict[str, float]
    iterations: int
    converged: bool
    wall_time_s: float
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    action_information_share: np.ndarray | None = None
    action_identifiable: np.ndarray | None = None
    beta: float = float("nan")
    beta_std: float = float("nan")
    gamma: float = float("nan")
    gamma_std: float = float("nan")

    def __post_init__(self) -> None:
        n_actions = self.probs.shape[1] if np.ndim(self.probs) == 3 else N_ACTIONS
        if self.action_information_share is None:
            self.action_information_share = np.repeat(np.asarray(self.information_share, dtype=np.float64)[:, None], n_actions, axis=1)
        if self.action_identifiable is None:
            self.action_identifiable = np.repeat(np.asarray(self.identifiable, dtype=bool)[:, None], n_actions, axis=1)

    def fitted_config(self, config: EstimatorConfig) -> EstimatorConfig:
        """``config`` with this fit's beta and gamma where it has them (estimated with
        ``estimate_beta`` / ``estimate_gamma``): the model the estimate's policy belongs to."""
        updates = {name: float(v) for name, v in (("beta", self.beta), ("gamma", self.gamma)) if np.isfinite(v)}
        return config.with_updates(**updates) if updates else config

    def interval(self, level: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
        """Central ``level`` Laplace interval of each outcome probability,
        ``clip(p +- z prob_std, 0, 1)`` with z the normal quantile; ``(lower, upper)``,
        (K, A, O) each, NaN where the std is."""
        from scipy.stats import norm

        half = float(norm.ppf(0.5 + level / 2)) * np.asarray(self.prob_std, dtype=np.float64)
        return np.clip(self.probs - half, 0.0, 1.0), np.clip(self.probs + half, 0.0, 1.0)

    @classmethod
    def from_fit(
        cls,
        method: str,
        problem: IRLDProblem,
        *,
        theta: np.ndarray | None = None,
        probs: np.ndarray | None = None,
        uncertainty: Uncertainty | None = None,
        reward: np.ndarray,
        Q: np.ndarray,
        V: np.ndarray,
        pi: np.ndarray,
        log_likelihood: dict[str, float],
        iterations: int,
        converged: bool,
        t0: float,
        message: str = "",
        extra: dict[str, Any] | None = None,
        beta: float | None = None,
        beta_std: float = float("nan"),
        ambiguous: np.ndarray | None = None,
    ) -> Estimate:
        """The one way an estimator builds its Estimate.

        Give ``theta`` (probs = softmax(theta)) or ``probs`` (theta = their centred
        logits), or both.  ``uncertainty`` None means not computed (NaN).  The
        identifiable flags are :func:`~.uncertainty.identifiability` of the
        per-(tile type, action) information share at ``problem.config.identifiable_share``
        and the probabilities' std at ``problem.config.identifiable_std`` (of the outcomes
        ``identifiable_outcomes`` names), less the pairs ``ambiguous`` names (optima of J as
        likely as this one that disagree on them, :func:`~.uncertainty.ambiguous_pairs`);
        ``beta`` None is ``problem.config.beta``; ``wall_time_s`` is the time since
        ``t0`` (``time.perf_counter()``).
        """
        if theta is None:
            if probs is None:
                raise ParameterError("an estimate needs theta or probs")
            theta = logits_from_probs(probs)
        elif probs is None:
            probs = outcome_probs(theta)
        uncertainty = Uncertainty.not_computed(probs.shape) if uncertainty is None else uncertainty
        action_share = uncertainty.per_action_share()
        c = problem.config
        flags = identifiability(
            action_share,
            c.identifiable_share,
            prob_std=uncertainty.prob_std,
            std_limit=c.identifiable_std,
            outcomes=c.identifiable_outcomes,
            ambiguous=ambiguous,
        )
        return cls(
            method=method,
            tile_names=problem.tile_map.tile_names,
            theta=theta,
            probs=probs,
            prob_std=uncertainty.prob_std,
            information_share=uncertainty.information_share,
            identifiable=flags.tile_types,
            reward=reward,
            Q=Q,
            V=V,
            pi=pi,
            log_likelihood=dict(log_likelihood),
            iterations=iterations,
            converged=converged,
            wall_time_s=time.perf_counter() - t0,
            message=message,
            extra=extra or {},
            action_information_share=action_share,
            action_identifiable=flags.actions,
            beta=float(problem.config.beta if beta is None else beta),
            beta_std=float(beta_std),
            gamma=float(problem.config.gamma),
        )

    def widened(
        self,
        problem: IRLDProblem,
        factor: np.ndarray | None = None,
        withheld: np.ndarray | None = None,
        std_limit: float | None = None,
    ) -> Estimate:
        """This estimate with the posterior variance of each (tile type, action)'s
        probabilities multiplied by ``factor`` (K, A) >= 1 (information the fit counted that
        the data do not carry, e.g. :func:`~irld_ros.core.observation.missing_information`),
        the information shares lowered to match (``1 - factor * (1 - share)``) and the flags
        re-derived by the one rule (:func:`~.uncertainty.identifiability`), the pairs the fit
        found ambiguous and those ``withheld`` (K, A) names not claimed; ``std_limit``: the rule's
        ``identifiable_std`` (None: the configured one).
        ``extra["variance_factor"]`` and ``extra["ambiguous_pairs"]`` keep what was applied."""
        shape = np.asarray(self.action_identifiable).shape
        factor = np.ones(shape) if factor is None else np.maximum(np.asarray(factor, dtype=np.float64), 1.0)
        known = self.extra.get("ambiguous_pairs")
        ambiguous = np.zeros(shape, bool) if known is None or np.shape(known) != shape else np.asarray(known, dtype=bool)
        if withheld is not None:
            ambiguous = ambiguous | np.asarray(withheld, dtype=bool)
        if (np.all(factor == 1.0) and withheld is None and std_limit is None) or not np.isfinite(
            np.asarray(self.prob_std, dtype=np.float64)
        ).any():
            return self
        c = problem.config
        prob_std = np.minimum(np.asarray(self.prob_std, dtype=np.float64) * np.sqrt(factor)[:, :, None], MAX_PROB_STD)
        action_share = np.clip(1.0 - factor * (1.0 - np.asarray(self.action_information_share, dtype=np.float64)), 0.0, 1.0)
        share = np.clip(1.0 - factor.mean(axis=1) * (1.0 - np.asarray(self.information_share, dtype=np.float64)), 0.0, 1.0)
        flags = identifiability(
            action_share,
            c.identifiable_share,
            prob_std=prob_std,
            std_limit=c.identifiable_std if std_limit is None else std_limit,
            outcomes=c.identifiable_outcomes,
            ambiguous=ambiguous,
        )
        return replace(
            self,
            prob_std=prob_std,
            information_share=share,
            action_information_share=action_share,
            identifiable=flags.tile_types,
            action_identifiable=flags.actions,
            extra=self.extra | {"variance_factor": factor, "ambiguous_pairs": ambiguous.tolist()},
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no per-state arrays but the reward)."""
        return {
            "method": self.method,
            "tile_names": list(self.tile_names),
            "actions": list(ACTIONS),
            "outcomes": list(ACTIONS),
            "theta": self.theta.tolist(),
            "theta_probs": self.probs.tolist(),
            "prob_std": np.where(np.isfinite(self.prob_std), self.prob_std, -1.0).tolist(),
            "information_share": self.information_share.tolist(),
            "identifiable": {n: bool(v) for n, v in zip(self.tile_names, self.identifiable)},
            "action_information_share": np.nan_to_num(np.asarray(self.action_information_share), nan=-1.0).tolist(),
            "action_identifiable": {
                n: {a: bool(v) for a, v in zip(ACTIONS, row)} for n, row in zip(self.tile_names, np.asarray(self.action_identifiable))
            },
            "beta": self.beta if np.isfinite(self.beta) else None,
            "beta_std": self.beta_std if np.isfinite(self.beta_std) else None,
            "gamma": self.gamma if np.isfinite(self.gamma) else None,
            "gamma_std": self.gamma_std if np.isfinite(self.gamma_std) else None,
            "log_likelihood": dict(self.log_likelihood),
            "iterations": self.iterations,
            "converged": self.converged,
            "wall_time_s": self.wall_time_s,
            "message": self.message,
        }


class Estimator(Protocol):
    """The interface shared by every method (MLE, ED, SERD, neural)."""

    name: str

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Estimate the dynamics from demonstrations, optionally warm-started."""
        ...
