"""The observed information of ED's J by second-order adjoints (the Laplace step's Hessian).

``H = -d^2 J / d theta^2`` splits into the action likelihood ``L_pi``, which depends on
theta through the soft Bellman fixed point Q*, and the closed-form terms (the transition
likelihood ``L_T`` and the log prior), which do not.

Action likelihood.  Its gradient (:mod:`.objective`, eq. 2.12-2.14) is

    g_Q = beta (N - N_s pi),   (I - gamma P_w)^T nu = c(g_Q),   lam = g_Q + gamma w nu,
    dJ/dp[k, a, o] = gamma sum_{i in k} lam[a, i] V(succ[o, i]),   dJ/dtheta = softmax_backward(p, dJ/dp).

Column j of its Hessian is the directional derivative of that chain along
``theta_j = theta[k, b, o']`` (forward mode through the adjoint): with
``dp = p[k, b, o'] (e_o' - p[k, b])`` on row (k, b),

    dV_j, dQ_j          forward sensitivities (:func:`~irld_ros.core.implicit.forward_value_sensitivities`)
    dpi = beta pi (dQ - E_pi dQ),   dg_Q = -beta N_s dpi,
    dw  = dpi  (LSE, mellowmax)  or  dpi (1 + beta (Q - V)) + beta pi (dQ - dV)  (Boltzmann),
    (I - gamma P_w)^T dnu = dc + gamma * sum_{i, o: succ[o, i] = s'} dP_w[o, i] nu[i],
    dlam = dg_Q + gamma (dw nu + w dnu),
    d(dJ/dp)[k', a, o] = gamma sum_{i in k'} (dlam[a, i] V(succ[o, i]) + lam[a, i] dV_j(succ[o, i])),

and the softmax chain rule's own derivative.  The adjoint tangents dnu need no solves:
dnu_j enters column j only as ``J_p U^T dnu_j`` with ``U[i, m] = gamma^2 w[a, i]
V(succ[o, i])`` on the states of ``m = (k', a, o)``, and ``U J_p`` is gamma times the
forward right-hand sides, so that term is ``gamma dV^T r_j`` (r_j the right-hand side of
dnu_j's system).  The Hessian thus costs the forward sensitivities (one sparse LU and
``K * A * (O - 1)`` triangular solves, or as many Krylov solves on large maps), one
adjoint solve and O(S P) vector work, where finite differences of the gradient cost
``K * 20 + 1`` further evaluations.  It is the exact observed information (no
finite-difference truncation); it agrees with :meth:`~.objective.EDObjective.neg_hessian`
up to that method's O(step) error.

Closed-form terms.  ``L_T`` and the prior need no fixed point: their Hessian is the
central difference of their closed-form gradient (2P cheap evaluations, error
O(step^2); exact for the quadratic pooling prior).
"""

from __future__ import annotations

import numpy as np

from ..dynamics import outcome_probs
from ..implicit import ForwardSensitivities, forward_value_sensitivities
from ..planning import BellmanKernel
from .objective import PROBE_ADJOINT_RTOL, PROBE_MAX_BACKUPS, PROBE_VI_TOL, EDObjective, transition_log_likelihood
from .pooling import pooling_log_prior
from .uncertainty import laplace_uncertainty, rule_std

CLOSED_FORM_STEP = 1e-5
"""Central-difference step in the logits for the Hessian of the closed-form terms."""


def closed_form_gradient(objective: EDObjective, theta: np.ndarray) -> np.ndarray:
    """dJ/dtheta of the terms without the fixed point: ``L_T`` + Dirichlet + pooling (K, A, O)."""
    probs = outcome_probs(theta)
    _, g_T = transition_log_likelihood(probs, objective.stats)
    _, g_pool = pooling_log_prior(theta, objective.problem.config.pooling_strength)
    return g_T + objective.problem.prior.grad_logits(probs) + g_pool


def closed_form_hessian(objective: EDObjective, theta: np.ndarray, step: float = CLOSED_FORM_STEP) -> np.ndarray:
    """``d^2 (L_T + log prior) / d theta^2`` (P, P) by central differences of :func:`closed_form_gradient`.

    The terms are separate per tile type (the transition likelihood and the Dirichlet per
    (tile type, action), the pooling per tile type), so the Hessian is block diagonal with
    one (A O) x (A O) block per tile type, and one pair of differences moving logit (a, o)
    of every tile type at once gives that column of every block: 2 A O gradients whatever K.
    """
    K = theta.shape[0]
    m = theta[0].size
    blocks = np.empty((K, m, m))
    for j in range(m):
        e = np.zeros_like(theta)
        e.reshape(K, m)[:, j] = step
        plus = closed_form_gradient(objective, theta + e).reshape(K, m)
        minus = closed_form_gradient(objective, theta - e).reshape(K, m)
        blocks[:, :, j] = (plus - minus) / (2 * step)
    H = np.zeros((K * m, K * m))
    for k in range(K):
        H[k * m : (k + 1) * m, k * m : (k + 1) * m] = blocks[k]
    return H


def _propagate(kernel: BellmanKernel, x: np.ndarray) -> np.ndarray:
    """``gamma sum_o p[g(i), a, o] x(succ[o, i])``: the backup's linear part; (A, S)."""
    xn = np.take(x, kernel.layout.succ_t)
    out = np.empty((kernel.n_actions, x.size))
    for gp, sl in zip(kernel.gp, kernel.slices):
        np.matmul(gp, xn[:, sl], out=out[:, sl])
    return out


def _scatter_to_successors(kernel: BellmanKernel, values: np.ndarray) -> np.ndarray:
    """``out[s'] = sum_{i, o: succ[o, i] = s'} values[o, i]``; (S,)."""
    succ_t = kernel.layout.succ_t
    return np.bincount(succ_t.reshape(-1), weights=values.reshape(-1), minlength=succ_t.shape[1])


def policy_hessian(
    kernel: BellmanKernel,
    *,
    Q: np.ndarray,
    V: np.ndarray,
    pi: np.ndarray,
    N: np.ndarray,
    beta: float,
    backup: str,
    fwd: ForwardSensitivities | None = None,
    method: str = "auto",
    device: str = "cpu",
) -> np.ndarray:
    """``d^2 L_pi / d theta^2`` (P, P) at the fixed point, by the second-order adjoint (module docstring).

    ``Q``, ``pi``, ``N`` (action counts) action-major (A, S) and ``V`` (S,) in the
    kernel's layout; ``fwd`` the forward sensitivities at that point (computed by
    ``method`` if None: one sparse LU, or Krylov solves on large maps, those on the torch
    device ``device`` unless it is "cpu").
    Column ``j = (k * A + b) * O + o'`` is the derivative along ``theta[k, b, o']``.
    """
    gamma = kernel.gamma
    p = kernel.tables
    G, A_n, O = p.shape
    n_par = G * A_n * O
    if fwd is None:
        fwd = forward_value_sensitivities(kernel, Q=Q, V=V, pi=pi, beta=beta, backup=backup, method=method, device=device)
    N_s = N.sum(axis=0)
    w = kernel.weights(Q, V, pi, beta, backup)
    g_Q = beta * (N - N_s * pi)
    c = _scatter_to_successors(kernel, kernel.weighted_outcomes(g_Q))
    nu = np.asarray(fwd.solve_t(c)).reshape(-1)
    lam = g_Q + gamma * w * nu
    V_next = np.take(V, kernel.layout.succ_t)  # (O, S)
    grad_p = np.stack([gamma * (lam[:, sl] @ V_next[:, sl].T) for sl in kernel.slices])  # (G, A, O)
    boltzmann_gain = 1.0 + beta * (Q - V) if backup == "boltzmann" else None

    def tangents(j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(dp row (O,), dV (S,), dg_Q (A, S), dw (A, S))`` along column j."""
        k, b, o = np.unravel_index(j, (G, A_n, O))
        sl = kernel.slices[k]
        dp = -p[k, b, o] * p[k, b]
        dp[o] += p[k, b, o]
        dV = fwd.dV[:, j]
        dQ = _propagate(kernel, dV)
        dQ[b, sl] += fwd.D[sl, j]
        dpi = beta * pi * (dQ - np.einsum("as,as->s", pi, dQ))
        dw = dpi if boltzmann_gain is None else dpi * boltzmann_gain + beta * pi * (dQ - dV)
        return dp, dV, -beta * N_s * dpi, dw

    # pass 1: the adjoint systems' right-hand sides r_j, (I - gamma P_w)^T dnu_j = r_j
    r = np.zeros((V.size, n_par))
    for j in range(n_par):
        k, b, _ = np.unravel_index(j, (G, A_n, O))
        sl = kernel.slices[k]
        if sl.stop <= sl.start:
            continue
        dp, _, dg, dw = tangents(j)
        dc = kernel.weighted_outcomes(dg)
        dc[:, sl] += np.outer(dp, g_Q[b, sl])
        dcw = kernel.weighted_outcomes(dw)
        dcw[:, sl] += np.outer(dp, w[b, sl])
        dc += gamma * dcw * nu
        r[:, j] = _scatter_to_successors(kernel, dc)
    # pass 2: every term but dnu's; dnu enters column j of H only as J_p U^T dnu_j with
    # U[i, m] = gamma^2 w[a, i] V(succ[o, i]) on the states of m = (k', a, o), and U J_p is
    # gamma times the forward right-hand sides, so that term is gamma dV^T r_j: no adjoint solves.
    centred = grad_p - np.sum(p * grad_p, axis=-1, keepdims=True)
    H = gamma * (fwd.dV.T @ r)
    for j in range(n_par):
        k, b, _ = np.unravel_index(j, (G, A_n, O))
        if kernel.slices[k].stop <= kernel.slices[k].start:
            continue
        dp, dV, dg, dw = tangents(j)
        dlam = dg + gamma * dw * nu
        dVn = np.take(dV, kernel.layout.succ_t)
        dgp = np.stack([gamma * (dlam[:, s] @ V_next[:, s].T + lam[:, s] @ dVn[:, s].T) for s in kernel.slices])
        dp_full = np.zeros_like(p)
        dp_full[k, b] = dp
        # d/dtheta_j of p * (g - sum_o p g)
        col = dp_full * centred + p * (dgp - np.sum(dp_full * grad_p + p * dgp, axis=-1, keepdims=True))
        H[:, j] += col.reshape(-1)
    return H


def adjoint_neg_hessian(objective: EDObjective, theta: np.ndarray, R: np.ndarray | None = None, *, method: str = "auto") -> np.ndarray:
    """Observed information ``-d^2 J / d theta^2`` (P, P) of an ED objective at ``theta``.

    The fixed point is solved to ``PROBE_VI_TOL`` (as the finite-difference route does),
    then the action likelihood's Hessian comes from :func:`policy_hessian` and the
    closed-form terms' from :func:`closed_form_hessian`; symmetrised.  On a torch
    ``config.device`` the forward sensitivities' Krylov solves (large maps) run there.  An objective of
    another likelihood (a subclass, e.g. with unobserved actions) keeps its own
    :meth:`~.objective.EDObjective.neg_hessian` (finite differences of its exact gradient).
    """
    if type(objective) is not EDObjective:
        return objective.neg_hessian(theta, R)
    c = objective.problem.config
    out = objective(theta, R, need_grad=False)
    V_scale = float(np.max(np.abs(out.vi.V)))
    tol = min(c.vi_tol, max(PROBE_VI_TOL, 1e3 * np.finfo(float).eps * V_scale * c.gamma / (1.0 - c.gamma)))
    out = objective(theta, R, need_grad=False, vi_tol=tol, adjoint_rtol=PROBE_ADJOINT_RTOL, vi_max_iter=PROBE_MAX_BACKUPS)
    kernel = objective.kernel(outcome_probs(theta))
    order = objective.layout.order
    R_layout = None if R is None else np.asarray(R, dtype=np.float64)[order]
    Q = kernel.q_values(kernel.from_states(out.vi.V), R_layout)
    V, pi = kernel.soft(Q, objective.beta, c.backup)
    N = np.ascontiguousarray(np.asarray(objective.stats.action_counts, dtype=np.float64)[order].T)
    H = policy_hessian(kernel, Q=Q, V=V, pi=pi, N=N, beta=objective.beta, backup=c.backup, method=method, device=c.device)
    H += closed_form_hessian(objective, theta)
    return -0.5 * (H + H.T)


LAG_GROWTH = 1.25
"""A warm fit reuses the last fit's action-likelihood information until the transitions
have grown by this factor since it was computed ..."""
LAG_MOVE = 1.0
"""... and while the estimate has moved by at most this Mahalanobis distance (in the
current information) from the logits it was computed at ..."""
LAG_LOG_BETA = 0.05
"""... and while beta (``estimate_beta``) has moved by at most this in log (5 %) since ..."""
LAG_SHARE_MARGIN = 0.2
"""... and while no (tile type, action)'s lagged information share lies within this of
``identifiable_share`` (nor, with ``identifiable_std`` < 1, its largest std within
this fraction of that limit, for the std the rule reads): a flag the lag could flip is recomputed."""


def near_a_flag_threshold(objective: EDObjective, theta: np.ndarray, neg_hessian: np.ndarray) -> bool:
    """Whether an identifiability flag of ``neg_hessian``'s Laplace uncertainty is within the
    lag's margin of its threshold (:data:`LAG_SHARE_MARGIN`; the rule is :func:`~.uncertainty.identifiability`)."""
    c = objective.problem.config
    u = laplace_uncertainty(neg_hessian, outcome_probs(theta), objective.problem.prior)
    share = u.per_action_share()
    if np.any(~np.isfinite(share)) or np.any(np.abs(share - c.identifiable_share) < LAG_SHARE_MARGIN):
        return True
    if c.identifiable_std < 1.0:
        worst = rule_std(u.prob_std, c.identifiable_outcomes)
        return bool(np.any(~np.isfinite(worst)) or np.any(np.abs(worst - c.identifiable_std) < LAG_SHARE_MARGIN * c.identifiable_std))
    return False


def lagged_neg_hessian(objective: EDObjective, theta: np.ndarray, previous: dict | None) -> tuple[np.ndarray, dict[str, object]]:
    """The observed information for a warm online update, with the action likelihood's part lagged.

    ``H = H_pi + H_closed``: the closed-form part (transition likelihood and prior) is
    always recomputed at ``theta`` on the current data (cheap, exact); the action
    likelihood's ``H_pi`` (the part through the fixed point, the costly one) is
    ``previous["action_information"]`` while the data have grown by less than
    :data:`LAG_GROWTH` since it was computed, ``theta`` has moved by at most
    :data:`LAG_MOVE` from where it was, beta (the objective's) by at most
    :data:`LAG_LOG_BETA` in log, and no flag is near its threshold
    (:func:`near_a_flag_threshold`), else it is recomputed by :func:`adjoint_neg_hessian`.  The lag: ``H_pi`` misses the actions of at most
    ``LAG_GROWTH - 1`` of the data (25 %: a share can read a little low, never high, for
    the actions they add).  ``previous`` is an earlier estimate's ``extra``; returns H
    and the entries to put in this estimate's ``extra``.
    """
    n = float(objective.stats.n_transitions)
    H_closed = closed_form_hessian(objective, theta)
    H_closed = -0.5 * (H_closed + H_closed.T)
    prev = previous or {}
    H_pi = prev.get("action_information")
    at_n = float(prev.get("action_information_transitions", 0.0))
    at_theta = prev.get("action_information_theta")
    at_beta = float(prev.get("action_information_beta", objective.beta))
    reuse = (
        type(objective) is EDObjective
        and isinstance(H_pi, np.ndarray)
        and H_pi.shape == (theta.size, theta.size)
        and isinstance(at_theta, np.ndarray)
        and at_theta.shape == theta.shape
        and 0 < at_n <= n <= LAG_GROWTH * at_n
        and at_beta > 0
        and abs(float(np.log(objective.beta / at_beta))) <= LAG_LOG_BETA
    )
    if reuse:
        assert isinstance(H_pi, np.ndarray) and isinstance(at_theta, np.ndarray)
        d = (theta - at_theta).reshape(-1)
        reuse = float(d @ (H_pi + H_closed) @ d) <= LAG_MOVE**2 and not near_a_flag_threshold(objective, theta, H_pi + H_closed)
    if not reuse:
        H = adjoint_neg_hessian(objective, theta)
        H_pi, at_n, at_theta = H - H_closed, n, np.array(theta, dtype=np.float64, copy=True)
        return H, {
            "action_information": H_pi,
            "action_information_transitions": at_n,
            "action_information_theta": at_theta,
            "action_information_beta": float(objective.beta),
            "laplace_refreshed": True,
        }
    assert isinstance(H_pi, np.ndarray)
    return H_pi + H_closed, {
        "action_information": H_pi,
        "action_information_transitions": at_n,
        "action_information_theta": at_theta,
        "action_information_beta": at_beta,
        "laplace_refreshed": False,
    }
