"""Bilevel neural IRLD: a transition network whose Q is always soft-optimal under it.

The thesis's neural algorithms (Chapter 4, :mod:`irld_ros.experiments.neural_thesis`) treat Q_phi as a free
variable pulled toward Bellman consistency by a penalty, and every fault line follows
from that.  Here Q is never free: it is *the* soft-optimal Q of the current network.

    inner:  Q*(P_theta) = fixed point of  Q = R + gamma sum_o P_theta[s,a,o] V(succ[s,o])  (2.8)
            (exact soft value iteration; grid state spaces are small)
    outer:  max_theta  J(theta) = L_pi(Q*(P_theta)) + L_T(P_theta) + log p(P_theta) - lambda_W |W|^2

with ``P_theta[s, a, :] = softmax(T_theta(features(s), a))`` the network's per-state
outcome probabilities (eq. 3.6, 3.7; the tabular prior spread over states, see
:mod:`.data`).  The action term's gradient goes through the Bellman fixed point
by the adjoint of :mod:`irld_ros.core.implicit` (eq. 2.12-2.14):

    dL_pi / dP[s, a, o] = gamma * lambda[s, a] * V*(succ[s, o]),

and is back-propagated into the network with autograd (``P.backward(G)``); the
transition likelihood and the prior are ordinary autograd terms, so the transition
network is trained jointly on L_T.  The outer problem is solved with L-BFGS.

The default network is the ``tile_heads`` architecture (:mod:`.nets`): a
tile-type-level head theta_bar plus tile-gated per-state residuals initialised to zero
and penalised by ``lambda_W |W|^2``.  Its initial theta_bar is the count (MLE) estimate
(the thesis's theta <- MLE), so a tile type that neither the transitions nor the actions
inform keeps the Dirichlet prior mean: fault lines 3 and the Fig. 4.8 failure cannot
happen by construction.

Uncertainty: a Laplace approximation on theta_bar, the tile-type-level head, holding
the per-state residuals fixed: ``H = -d^2 J / d theta_bar^2`` by central differences of
the exact gradient; prob_std and the information share follow as for ED
(:mod:`.uncertainty`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from ...demos import Transitions
from ...dynamics import logits_from_probs, softmax
from ...errors import ParameterError
from ...implicit import softmax_backward, weighted_transition_matrix
from ...planning import SoftVIResult, soft_value_iteration
from ..base import Estimate, IRLDProblem, SufficientStats
from ..mle import count_estimate
from ..objective import action_log_likelihood
from ..uncertainty import Uncertainty, finite_difference_hessian, laplace_uncertainty
from .data import (
    StateGroups,
    per_state_log_likelihood_np,
    prior_log_prob_t,
    prior_state_weights,
    transition_log_likelihood_t,
)
from .nets import (
    DTYPE,
    TransitionNet,
    clone_state_dict,
    load_networks,
    resolve_device,
    save_networks,
    single_thread,
    state_action_features,
)


@dataclass(frozen=True)
class BilevelSettings:
    """Hyperparameters of the bilevel method (defaults used by ``method: neural``)."""

    hidden: int = 32
    """width of the transition network's hidden layers"""
    layers: int = 2
    """hidden layers of the transition network"""
    architecture: str = "tile_heads"
    """transition network: tile_heads (tile-level head + gated residual) or concat (thesis MLP)"""
    residual_weight: float = 1000.0
    """lambda_W: penalty on the tile-gated residual weights |W|^2 (per-state deviations)"""
    max_steps: int | None = None
    """L-BFGS iterations of the outer problem; None = EstimatorConfig.max_iter"""
    joint_steps: int = 200
    """L-BFGS iterations of the second stage (all weights) after the theta_bar stage"""
    head_first: bool = True
    """tile_heads: first solve the outer problem over theta_bar alone, then over all weights"""
    pretrain_steps: int = 300
    """concat architecture only: Adam steps fitting L_T + prior before the outer problem"""


def per_state_adjoint(
    *,
    Q: np.ndarray,
    V: np.ndarray,
    pi: np.ndarray,
    P: np.ndarray,
    succ: np.ndarray,
    g_Q: np.ndarray,
    beta: float,
    gamma: float,
    backup: str,
) -> np.ndarray:
    """Adjoint ``lambda[s, a]`` of the soft Bellman fixed point for *per-state* ``P`` (S, 5, 5).

    The system of :mod:`irld_ros.core.implicit` (eq. 2.12-2.14 in adjoint form),

        (I - gamma P_w^T) nu = c,   lambda = g_Q + gamma w nu,
        P_w[s, s'] = sum_{a, o: succ[s,o] = s'} w[s, a] P[s, a, o],
        c[s'] = sum_{s, a, o: succ[s,o] = s'} P[s, a, o] g_Q[s, a],

    with ``w = dV/dQ`` (pi for lse / mellowmax, ``pi (1 + beta (Q - V))`` for Boltzmann),
    ``P_w`` from :func:`irld_ros.core.implicit.weighted_transition_matrix` and one direct
    sparse solve.  :func:`irld_ros.core.implicit.adjoint_in_layout` works on one outcome
    table per tile type, which a network's per-state probabilities are not.
    """
    S = P.shape[0]
    w = pi * (1.0 + beta * (Q - V[:, None])) if backup == "boltzmann" else pi
    c = np.bincount(succ.reshape(-1), weights=np.einsum("sao,sa->so", P, g_Q).reshape(-1), minlength=S)
    P_w = weighted_transition_matrix(w, P, succ)
    system = (sp.identity(S, format="csr") - gamma * P_w.T).tocsc()
    nu = np.asarray(spla.spsolve(system, c)) if np.any(c) else np.zeros(S)
    lam: np.ndarray = g_Q + gamma * w * nu[:, None]
    return lam


def bilevel_action_gradient(
    problem: IRLDProblem, P: np.ndarray, action_counts: SufficientStats, *, Q0: np.ndarray | None = None
) -> tuple[float, np.ndarray, SoftVIResult, np.ndarray]:
    """Inner soft VI under per-state ``P`` (S, 5, 5) and ``dL_pi/dP`` by the adjoint.

    Implements eq. 2.8 (fixed point) and 2.12-2.14 in adjoint form:
    ``G[s, a, o] = gamma * lambda[s, a] * V*(succ[s, o])`` where
    ``(I - dF/dQ)^T lambda = dL_pi/dQ``.

    Returns:
        (L_pi value (log-likelihood, <= 0), G (S, 5, 5), the VI result, lambda (S, 5)).
    """
    c = problem.config
    vi = soft_value_iteration(
        problem.R, P, problem.succ, beta=c.beta, gamma=c.gamma, backup=c.backup, tol=c.vi_tol, Q0=Q0, kernels=c.kernels
    )
    l_pi, g_Q = action_log_likelihood(vi.pi, action_counts, c.beta)
    lam = per_state_adjoint(Q=vi.Q, V=vi.V, pi=vi.pi, P=P, succ=problem.succ, g_Q=g_Q, beta=c.beta, gamma=c.gamma, backup=c.backup)
    G = c.gamma * lam[:, :, None] * vi.V[problem.succ][:, None, :]
    return l_pi, G, vi, lam


def tile_mean_probs(P: np.ndarray, tile: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``p[k] = mean_{s: tile(s) = k} P[s]``; (K, 5, 5); ``fallback[k]`` for a tile type with no state."""
    out = np.array(fallback, dtype=np.float64, copy=True)
    for k in range(out.shape[0]):
        sel = tile == k
        if np.any(sel):
            out[k] = P[sel].mean(axis=0)
    return out


class BilevelObjective:
    """J(theta) of the module docstring for one network and data set (owns warm starts)."""

    def __init__(self, problem: IRLDProblem, data: Transitions, net: TransitionNet, device: torch.device) -> None:
        self.problem = problem
        self.net = net
        self.device = device
        self.stats = SufficientStats.from_transitions(problem.tile_map, data)
        self.groups = StateGroups.from_transitions(problem.tile_map, data)
        self.x = torch.as_tensor(state_action_features(problem.tile_map), dtype=DTYPE, device=device)
        self.row_tile = torch.as_tensor(np.repeat(problem.tile, 5), device=device)
        self.prior_w = prior_state_weights(problem)
        self.residual_weight = 1.0
        self.scale = 1.0 / max(self.groups.n_transitions, 1.0)
        self.Q: np.ndarray | None = None
        self.evaluations = 0
        self.terms: dict[str, float] = {}
        self.vi: SoftVIResult | None = None

    def state_probs(self) -> torch.Tensor:
        """The network's per-state outcome probabilities P[s, a, o]; (S, 5, 5)."""
        logits = self.net(self.x, self.row_tile)
        return torch.softmax(logits, dim=-1).reshape(-1, 5, 5)

    def loss_and_backward(self) -> float:
        """``-J / N`` with gradients accumulated into the network (for L-BFGS's closure)."""
        self.evaluations += 1
        P = self.state_probs()
        P_np = P.detach().cpu().numpy()
        l_pi, G, vi, _ = bilevel_action_gradient(self.problem, P_np, self.stats, Q0=self.Q)
        self.Q, self.vi = vi.Q, vi
        l_T = transition_log_likelihood_t(P, self.groups)
        l_prior = prior_log_prob_t(P, self.problem, self.prior_w)
        penalty = self.residual_weight * self.net.residual_penalty().to(self.device)
        surrogate = (P * torch.as_tensor(G, dtype=DTYPE, device=self.device)).sum()  # d/dtheta = dL_pi/dtheta (adjoint)
        J = surrogate + l_T + l_prior - penalty
        loss = -J * self.scale
        loss.backward()
        self.terms = {
            "action": l_pi,
            "transition": float(l_T.detach()),
            "prior": float(l_prior.detach()),
            "residual_penalty": float(penalty.detach()),
        }
        self.terms["total"] = l_pi + self.terms["transition"] + self.terms["prior"]
        return -(self.terms["total"] - self.terms["residual_penalty"]) * self.scale


def tile_head_gradient(
    problem: IRLDProblem,
    stats: SufficientStats,
    groups: StateGroups,
    prior_w: np.ndarray,
    theta_bar: np.ndarray,
    residual: np.ndarray,
    Q0: np.ndarray | None,
) -> np.ndarray:
    """Exact dJ/dtheta_bar (K, 5, 5) with the per-state residual logits (S, 5, 5) held fixed.

    Per state the logits are ``theta_bar[tile(s)] + residual[s]``; the three terms of J
    (action via the adjoint, transitions, prior) are differentiated per state and summed
    over the states of each tile type.  Used for the Laplace approximation.
    """
    tile = problem.tile
    P = softmax(theta_bar[tile] + residual, axis=-1)
    _, G, _, _ = bilevel_action_gradient(problem, P, stats, Q0=Q0)
    _, g_T = per_state_log_likelihood_np(P, groups)
    g_prior = prior_w[:, None, None] * (problem.prior.mean[tile] - P)
    g_logits = softmax_backward(P, G) + g_T + g_prior
    K = problem.tile_map.n_tile_types
    grad = np.zeros((K,) + P.shape[1:])
    np.add.at(grad, tile, g_logits)
    return grad


def build_transition_net(problem: IRLDProblem, settings: BilevelSettings, device: torch.device) -> TransitionNet:
    """A seeded transition network (EstimatorConfig.seed) on ``device``."""
    n_features = problem.tile_map.n_tile_types + 2 + 5
    torch.manual_seed(problem.config.seed)
    return TransitionNet(
        n_features, problem.tile_map.n_tile_types, hidden=settings.hidden, layers=settings.layers, architecture=settings.architecture
    ).to(device)


def net_meta(problem: IRLDProblem, settings: BilevelSettings) -> dict[str, Any]:
    """What must match for a state dict to be reused (JSON-safe)."""
    return {"n_tile_types": problem.tile_map.n_tile_types, "n_features": problem.tile_map.n_tile_types + 7} | {
        k: v for k, v in asdict(settings).items() if k in ("hidden", "layers", "architecture")
    }


def pretrain_mle(objective: BilevelObjective, steps: int, *, lr: float = 1e-2) -> None:
    """theta <- MLE(T_theta | tau) (Algorithm 1, line 2): Adam on L_T + prior only."""
    opt = torch.optim.Adam(objective.net.parameters(), lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        P = objective.state_probs()
        loss = (
            -(transition_log_likelihood_t(P, objective.groups) + prior_log_prob_t(P, objective.problem, objective.prior_w))
            * objective.scale
        )
        loss.backward()
        opt.step()


class NeuralEstimator:
    """``method: neural``: the bilevel transition-network estimator (module docstring)."""

    name = "neural"

    def __init__(self, settings: BilevelSettings | None = None) -> None:
        self.settings = settings or BilevelSettings()

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Maximise J(theta) by L-BFGS through the soft Bellman fixed point; see the module docstring.

        ``warm_start.extra["state_dict"]`` (with a matching ``extra["net_meta"]``)
        restores the transition network; its Q warm-starts the inner VI.
        """
        with single_thread():
            return self._fit(problem, data, warm_start)

    def _fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None) -> Estimate:
        t0 = time.perf_counter()
        s = self.settings
        device = resolve_device(problem.config.device)
        net = build_transition_net(problem, s, device)
        objective = BilevelObjective(problem, data, net, device)
        objective.residual_weight = s.residual_weight
        meta = net_meta(problem, s)
        warm = False
        if warm_start is not None and warm_start.extra.get("net_meta") == meta and "state_dict" in warm_start.extra:
            net.load_state_dict(warm_start.extra["state_dict"])
            warm = True
            if warm_start.Q.shape == (problem.tile_map.n_states, 5):
                objective.Q = warm_start.Q.copy()
        elif s.architecture == "tile_heads":
            init = count_estimate(problem, objective.stats)
            if warm_start is not None and warm_start.probs.shape == init.shape:
                init = warm_start.probs
            with torch.no_grad():
                net.theta_bar.copy_(torch.as_tensor(logits_from_probs(init), dtype=DTYPE))
        else:
            pretrain_mle(objective, s.pretrain_steps)
        max_steps = s.max_steps if s.max_steps is not None else problem.config.max_iter
        curve: list[float] = []
        iterations = 0
        stages: list[list[torch.nn.Parameter]] = [list(net.parameters())]
        if s.architecture == "tile_heads" and s.head_first and not warm:
            stages.insert(0, [net.theta_bar])
        converged = True
        for i, params in enumerate(stages):
            steps = max_steps if i == 0 else min(max_steps, s.joint_steps)
            n_iter = self._lbfgs(objective, params, steps, curve)
            iterations += n_iter
            converged = converged and n_iter < steps  # stopped by a tolerance, not the iteration limit
        with torch.no_grad():
            P = objective.state_probs().cpu().numpy()
        l_pi, _, vi, _ = bilevel_action_gradient(problem, P, objective.stats, Q0=objective.Q)
        l_T, _ = per_state_log_likelihood_np(P, objective.groups)
        fallback = softmax(net.theta_bar.detach().cpu().numpy(), axis=-1) if s.architecture == "tile_heads" else problem.prior.mean
        mean_probs = tile_mean_probs(P, problem.tile, fallback)
        l_prior = float(np.sum(objective.prior_w[:, None, None] * problem.prior.mean[problem.tile] * np.log(np.maximum(P, 1e-12))))
        terms = {"action": l_pi, "transition": l_T, "prior": l_prior, "total": l_pi + l_T + l_prior}
        uncertainty = self._uncertainty(problem, objective, net, P, mean_probs, vi.Q)
        if not np.all(np.isfinite(P)):
            raise ParameterError("the neural estimate diverged (non-finite probabilities); lower beta or raise prior_strength")
        return Estimate.from_fit(
            self.name,
            problem,
            probs=mean_probs,
            uncertainty=uncertainty,
            reward=problem.R,
            Q=vi.Q,
            V=vi.V,
            pi=vi.pi,
            log_likelihood=terms,
            iterations=iterations,
            converged=converged,
            t0=t0,
            message=f"bilevel L-BFGS, {objective.evaluations} evaluations" + (", warm-started" if warm else ""),
            extra={
                "state_dict": clone_state_dict(net),
                "net_meta": meta,
                "state_probs": P,
                "curve": curve,
                "evaluations": objective.evaluations,
            },
        )

    @staticmethod
    def _lbfgs(objective: BilevelObjective, params: list[torch.nn.Parameter], max_steps: int, curve: list[float]) -> int:
        """L-BFGS (strong Wolfe) on ``params`` of the outer problem; returns its iterations."""
        opt = torch.optim.LBFGS(
            params,
            lr=1.0,
            max_iter=max_steps,
            max_eval=int(max_steps * 1.5) + 1,
            history_size=20,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-9,
            tolerance_change=1e-12,
        )

        def closure() -> torch.Tensor:
            objective.net.zero_grad()
            value = objective.loss_and_backward()
            curve.append(-value / objective.scale)
            return torch.tensor(value, dtype=DTYPE)

        opt.step(closure)
        return int(opt.state[opt._params[0]].get("n_iter", 0))

    def _uncertainty(
        self, problem: IRLDProblem, objective: BilevelObjective, net: TransitionNet, P: np.ndarray, mean_probs: np.ndarray, Q: np.ndarray
    ) -> Uncertainty | None:
        """Laplace on theta_bar (tile_heads); None (not computed) for the concat architecture or ``uncertainty: none``."""
        if problem.config.uncertainty != "laplace" or net.architecture != "tile_heads":
            return None
        theta_bar = net.theta_bar.detach().cpu().numpy()
        logits = np.log(np.maximum(P, 1e-300))
        residual = logits - logits.max(axis=-1, keepdims=True) - theta_bar[problem.tile]

        # softmax is shift-invariant per row, so theta_bar[tile] + residual reproduces P.
        def grad(x: np.ndarray) -> np.ndarray:
            return tile_head_gradient(
                problem, objective.stats, objective.groups, objective.prior_w, x.reshape(theta_bar.shape), residual, Q
            ).reshape(-1)

        H = -finite_difference_hessian(grad, theta_bar.reshape(-1))
        return laplace_uncertainty(H, mean_probs, problem.prior)


def save_estimate_networks(estimate: Estimate, path: str | Path) -> None:
    """Write a neural Estimate's transition network (state dict + meta) for a later warm start.

    The file holds tensors and plain metadata only; read it with
    :func:`load_warm_start_extra` (``torch.load(..., weights_only=True)``).
    """
    if "state_dict" not in estimate.extra or "net_meta" not in estimate.extra:
        raise ParameterError(f"estimate of method {estimate.method!r} carries no network to save")
    save_networks(path, {"transition": estimate.extra["state_dict"]}, dict(estimate.extra["net_meta"]))


def load_warm_start_extra(path: str | Path, *, device: str = "cpu") -> dict[str, Any]:
    """``{"state_dict", "net_meta"}`` read safely from a file of :func:`save_estimate_networks`.

    Put it into ``Estimate.extra`` of the estimate passed as ``warm_start`` (e.g. one
    restored from the node's JSON snapshot) to restore the network too.
    """
    state_dicts, meta = load_networks(path, device=device)
    if "transition" not in state_dicts:
        raise ParameterError(f"{str(path)!r} holds no transition network")
    return {"state_dict": state_dicts["transition"], "net_meta": meta}
