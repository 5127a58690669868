"""The observed information of ED's J by second-order adjoints (the Laplace step's Hessian).

``H = -d^2 J / d theta^2`` splits into the action likelihood ``L_pi``, which depends on
theta through the soft Bellman fixed point Q*, and the closed-form terms (the transition
likelihood ``L_T`` and the log prior), which do not.

Action likelihood.  Write the fixed point as ``Q = F(Q, theta)`` with
``F[a, i] = R[i] + gamma sum_o p[k(i), a, o] V(succ[o, i])`` (eq. 2.8) and
``L_pi(Q) = sum N log pi``.  With the first-order adjoint of the gradient
(:mod:`.objective`, eq. 2.12-2.14),

    g_Q = beta (N - N_s pi),   (I - gamma P_w)^T nu = c(g_Q),   lam = g_Q + gamma w nu,

the Lagrangian ``L_pi(Q) + lam . (F(Q, theta) - Q)`` gives the Hessian of ``L_pi(Q*(theta))``
exactly as (``dQ = dQ*/dtheta``, forward mode, eq. 2.13-2.14)

    d^2 L_pi = dQ^T T dQ  +  B + B^T  +  C,

* ``T`` block diagonal per state, ``T_s = rho_s Hess V_s - beta^2 N_s (diag pi_s - pi_s pi_s^T)``
  with ``rho = gamma nu`` (the weight of state s in ``lam . F_QQ``) and ``Hess V_s`` the
  backup's (LSE, mellowmax: ``beta (diag pi - pi pi^T)``; Boltzmann:
  ``beta (diag(w + pi) - w pi^T - pi w^T)``);
* ``B = J_p^T E``, ``E[(k, a, o), j] = gamma sum_{i in k} lam[a, i] dV_j(succ[o, i])``
  (theta and Q through p times V) and ``J_p`` the softmax Jacobian per (tile type, action) row;
* ``C[j, m] = sum grad_p d^2 p / dtheta_j dtheta_m`` within a row, ``grad_p[k, a, o] =
  gamma sum_{i in k} lam[a, i] V(succ[o, i])`` (eq. 2.13).

The Hessian thus costs the forward sensitivities (one sparse LU and ``K * A * (O - 1)``
triangular solves, or as many Krylov solves on large maps), one adjoint solve and GEMMs
over blocks of states (``dQ`` is formed block by block, never whole), where finite
differences of the gradient cost ``K * 20 + 1`` further evaluations.  It is the exact
observed information (no finite-difference truncation); it agrees with
:meth:`~.objective.EDObjective.neg_hessian` up to that method's O(step) error.

Closed-form terms.  ``L_T`` and the prior need no fixed point: their Hessian is the
central difference of their closed-form gradient (2P cheap evaluations, error
O(step^2); exact for the quadratic pooling prior).
"""

from __future__ import annotations

import numpy as np

from ..dynamics import outcome_probs
from ..implicit import KRYLOV_RTOL, KRYLOV_THREADS, ColumnSolver, ForwardSensitivities, forward_value_sensitivities
from ..planning import BellmanKernel
from .nuisance import logit
from .objective import (
    PROBE_ADJOINT_RTOL,
    PROBE_MAX_BACKUPS,
    EDObjective,
    backup_beta_derivative,
    probe_tolerance,
    transition_log_likelihood,
)
from .pooling import pooling_hessian_block
from .uncertainty import laplace_uncertainty, rule_std, softmax_jacobians

CLOSED_FORM_STEP = 1e-5
"""Central-difference step in the logits for the Hessian of the closed-form terms."""


def closed_form_gradient(objective: EDObjective, theta: np.ndarray) -> np.ndarray:
    """dJ/dtheta of the non-quadratic terms without the fixed point: ``L_T`` + Dirichlet
    (K, A, O); the pooling prior, quadratic, has its constant Hessian block instead."""
    probs = outcome_probs(theta)
    _, g_T = transition_log_likelihood(probs, objective.stats)
    return g_T + objective.problem.prior.grad_logits(probs)


def closed_form_hessian(objective: EDObjective, theta: np.ndarray, step: float = CLOSED_FORM_STEP) -> np.ndarray:
    """``d^2 (L_T + log prior) / d theta^2`` (P, P): central differences of :func:`closed_form_gradient`
    for the transition likelihood and the Dirichlet, the pooling prior's constant block
    (:func:`~.pooling.pooling_hessian_block`) added.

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
    strength = objective.problem.config.pooling_strength
    if strength > 0:
        blocks += strength * pooling_hessian_block()
    H = np.zeros((K * m, K * m))
    for k in range(K):
        H[k * m : (k + 1) * m, k * m : (k + 1) * m] = blocks[k]
    return H


STATE_BLOCK = 2048
"""States per block of :func:`policy_hessian`'s GEMMs: ``dQ`` of a block is (A, block, P)
(4 MB at 50 parameters), so the blocks stay in cache and nothing S x A x P is held."""


def _scatter_to_successors(kernel: BellmanKernel, values: np.ndarray) -> np.ndarray:
    """``out[s'] = sum_{i, o: succ[o, i] = s'} values[o, i]``; (S,)."""
    succ_t = kernel.layout.succ_t
    return np.bincount(succ_t.reshape(-1), weights=values.reshape(-1), minlength=succ_t.shape[1])


def value_hessian(
    kernel: BellmanKernel, Q: np.ndarray, V: np.ndarray, pi: np.ndarray, beta: float, backup: str
) -> tuple[np.ndarray, np.ndarray]:
    """``(d, x)`` with ``d^2 V(i) / dQ(., i)^2 = diag(d_i) - (x_i pi_i^T + pi_i x_i^T)``; each (A, S).

    LSE and mellowmax (eq. 2.4, 2.5): ``beta (diag pi - pi pi^T)``; Boltzmann (eq. 2.3, ``w``
    of :meth:`~.planning.BellmanKernel.weights`): ``beta (diag(w + pi) - w pi^T - pi w^T)``.
    """
    if backup == "boltzmann":
        w = kernel.weights(Q, V, pi, beta, backup)
        return beta * (w + pi), beta * w
    return beta * pi, 0.5 * beta * pi


def policy_moments(Q: np.ndarray, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(E_pi Q, z = Q - E_pi Q, Var_pi Q)`` per state of action-major ``Q``, ``pi``; (S,), (A, S), (S,)."""
    mean_Q = np.einsum("as,as->s", pi, Q)
    z = Q - mean_Q
    return mean_Q, z, np.einsum("as,as->s", pi, z * z)


def value_beta_derivatives(
    Q: np.ndarray, V: np.ndarray, pi: np.ndarray, beta: float, backup: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dV/dbeta, d^2V/dbeta^2, dw/dbeta)`` of the backup at fixed action-major ``Q``; (S,), (S,), (A, S).

    With ``z = Q - E_pi Q`` (:func:`policy_moments`): LSE and mellowmax ``dV = (E_pi Q - V) / beta``
    (eq. 2.4, 2.5), ``d^2V = Var_pi Q / beta - 2 (E_pi Q - V) / beta^2``, ``dw = pi z``; Boltzmann
    (eq. 2.3) ``dV = Var_pi Q``, ``d^2V = E_pi z^3``, ``dw = pi (z (2 + beta z) - beta Var_pi Q)``.
    """
    mean_Q, z, var = policy_moments(Q, pi)
    dV = backup_beta_derivative(Q, V, pi, beta, backup)
    if backup == "boltzmann":
        return dV, np.einsum("as,as->s", pi, z * z * z), pi * (z * (2.0 + beta * z) - beta * var)
    return dV, var / beta - 2.0 * (mean_Q - V) / beta**2, pi * z


def softmax_curvature(p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``sum_o g_o d^2 p_o / dtheta_j dtheta_m`` (O, O) of one softmax row ``p = softmax(theta)``."""
    gp = g * p
    gbar = float(gp.sum())
    return np.diag(gp) - np.outer(gp, p) - np.outer(p, gp) + gbar * np.outer(p, p) - gbar * softmax_jacobians(p)


def krylov_solver(device: str) -> ColumnSolver | None:
    """The forward sensitivities' Krylov solver on ``device`` (``EstimatorConfig.device``): None
    (numpy's BiCGSTAB per column) on "cpu", else one batched BiCGSTAB on that torch device
    (:func:`~irld_ros.core.implicit_torch.torch_krylov`, to the same relative residual)."""
    if device == "cpu":
        return None
    from ..implicit_torch import torch_krylov  # torch only on a torch device

    return torch_krylov(device, KRYLOV_RTOL, threads=KRYLOV_THREADS)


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
    log_beta: bool = False,
) -> np.ndarray:
    """``d^2 L_pi / d theta^2`` (P, P) at the fixed point, by the Lagrangian's second order (module docstring).

    ``log_beta``: also along ``u = log beta``, (P + 1, P + 1) with u last: beta enters the
    Lagrangian through ``L_pi`` and the backup (:func:`value_beta_derivatives`), and its
    forward sensitivity solves ``(I - gamma P_w) dV_beta = dV/dbeta`` (one more solve).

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
        fwd = forward_value_sensitivities(
            kernel, Q=Q, V=V, pi=pi, beta=beta, backup=backup, method=method, column_solver=krylov_solver(device)
        )
    N_s = N.sum(axis=0)
    w = kernel.weights(Q, V, pi, beta, backup)
    g_Q = beta * (N - N_s * pi)
    nu = np.asarray(fwd.solve_t(_scatter_to_successors(kernel, kernel.weighted_outcomes(g_Q)))).reshape(-1)
    rho = gamma * nu
    lam = g_Q + w * rho
    hess_d, hess_x = value_hessian(kernel, Q, V, pi, beta, backup)
    curv = beta * beta * N_s
    d = rho * hess_d - curv * pi  # T_s = diag(d_s) - (x_s pi_s^T + pi_s x_s^T)
    x = rho * hess_x - 0.5 * curv * pi
    succ_t = kernel.layout.succ_t
    V_next = np.take(V, succ_t)  # (O, S)
    n_col = n_par + 1 if log_beta else n_par
    if log_beta:
        dV_b, d2V_b, dw_b = value_beta_derivatives(Q, V, pi, beta, backup)
        y = np.asarray(fwd.solve(dV_b)).reshape(-1)  # dV*/dbeta
        _, z, var = policy_moments(Q, pi)
        L_Qb = (N - N_s * pi) - beta * N_s * pi * z + rho * dw_b  # d^2 Lagrangian / dQ dbeta
    H = np.zeros((n_col, n_col))
    E = np.zeros((G, A_n, O, n_col))
    L_Qb_dQ = np.zeros(n_col)
    grad_p = np.zeros((G, A_n, O))
    for k, sl in enumerate(kernel.slices):
        gp = gamma * p[k]
        grad_p[k] = gamma * (lam[:, sl] @ V_next[:, sl].T)
        for start in range(sl.start, sl.stop, STATE_BLOCK):
            blk = slice(start, min(start + STATE_BLOCK, sl.stop))
            dVn = fwd.dV[succ_t[:, blk]]  # (O, block, P)
            if log_beta:
                dVn = np.concatenate([dVn, y[succ_t[:, blk]][:, :, None]], axis=2)
            dQ = np.tensordot(gp, dVn, axes=(1, 0))  # (A, block, P): dQ_j = D_j + gamma P dV_j
            for a in range(A_n):
                cols = slice((k * A_n + a) * O, (k * A_n + a + 1) * O)
                dQ[a, :, cols] += fwd.D[blk, cols]
            H += dQ.reshape(-1, n_col).T @ (dQ * d[:, blk, None]).reshape(-1, n_col)
            XU = np.einsum("ac,acp->cp", x[:, blk], dQ).T @ np.einsum("ac,acp->cp", pi[:, blk], dQ)
            H -= XU + XU.T
            for o in range(O):
                E[k, :, o, :] += gamma * (lam[:, blk] @ dVn[o])
            if log_beta:
                L_Qb_dQ += np.einsum("acp,ac->p", dQ, L_Qb[:, blk])
    J_p = softmax_jacobians(p)  # (G, A, O, O), symmetric
    for k in range(G):
        for a in range(A_n):
            row = slice((k * A_n + a) * O, (k * A_n + a + 1) * O)
            pr = p[k, a]
            B = J_p[k, a] @ E[k, a]  # J_p^T E on the row's logits (the u column: p times dV*/dbeta)
            H[row, :] += B
            H[:, row] += B.T
            H[row, row] += softmax_curvature(pr, grad_p[k, a])
    if log_beta:
        H[:n_par, n_par] += L_Qb_dQ[:n_par]
        H[n_par, :n_par] += L_Qb_dQ[:n_par]
        H[n_par, n_par] += -float(N_s @ var) + float(rho @ d2V_b) + 2.0 * L_Qb_dQ[n_par]
        g_b = float(np.sum(N * z)) + float(rho @ dV_b)  # dL_pi / dbeta
        # to u = log beta: d/du = beta d/dbeta
        H[n_par, :n_par] *= beta
        H[:n_par, n_par] *= beta
        H[n_par, n_par] = beta * beta * H[n_par, n_par] + beta * g_b
    return H


def adjoint_neg_hessian(
    objective: EDObjective, theta: np.ndarray, R: np.ndarray | None = None, *, method: str = "auto", log_beta: bool = False
) -> np.ndarray:
    """Observed information ``-d^2 J / d theta^2`` (P, P) of an ED objective at ``theta``.

    ``log_beta``: of theta and ``u = log beta`` jointly, (P + 1, P + 1) with u last
    (:func:`policy_hessian`'s; no prior on u: the caller adds its own).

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
    tol = probe_tolerance(c.vi_tol, V_scale, objective.gamma)
    out = objective(theta, R, need_grad=False, vi_tol=tol, adjoint_rtol=PROBE_ADJOINT_RTOL, vi_max_iter=PROBE_MAX_BACKUPS)
    kernel = objective.kernel(outcome_probs(theta))
    order = objective.layout.order
    R_layout = None if R is None else np.asarray(R, dtype=np.float64)[order]
    Q = kernel.q_values(kernel.from_states(out.vi.V), R_layout)
    V, pi = kernel.soft(Q, objective.beta, c.backup)
    N = np.ascontiguousarray(np.asarray(objective.stats.action_counts, dtype=np.float64)[order].T)
    H = policy_hessian(
        kernel, Q=Q, V=V, pi=pi, N=N, beta=objective.beta, backup=c.backup, method=method, device=c.device, log_beta=log_beta
    )
    H[: theta.size, : theta.size] += closed_form_hessian(objective, theta)
    return -0.5 * (H + H.T)


LAG_GROWTH = 1.25
"""A warm fit reuses the last fit's action-likelihood information until the transitions
have grown by this factor since it was computed ..."""
LAG_MOVE = 1.0
"""... and while the estimate has moved by at most this Mahalanobis distance (in the
current information) from the logits it was computed at ..."""
LAG_LOG_BETA = 0.05
"""... and while beta (``estimate_beta``) has moved by at most this in log (5 %) since ..."""
LAG_LOGIT_GAMMA = 0.05
"""... and gamma (``estimate_gamma``) by at most this in logit since ..."""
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


def lagged_neg_hessian(
    objective: EDObjective, theta: np.ndarray, previous: dict | None, *, log_beta_curvature: float | None = None
) -> tuple[np.ndarray, dict[str, object]]:
    """The observed information for a warm online update, with the action likelihood's part lagged.

    ``H = H_pi + H_closed``: the closed-form part (transition likelihood and prior) is
    always recomputed at ``theta`` on the current data (cheap, exact); the action
    likelihood's ``H_pi`` (the part through the fixed point, the costly one) is
    ``previous["action_information"]`` while the data have grown by less than
    :data:`LAG_GROWTH` since it was computed, ``theta`` has moved by at most
    :data:`LAG_MOVE` from where it was, beta (the objective's) by at most
    :data:`LAG_LOG_BETA` in log, gamma by at most :data:`LAG_LOGIT_GAMMA` in logit, and no flag is near its threshold
    (:func:`near_a_flag_threshold`), else it is recomputed by :func:`adjoint_neg_hessian`.  The lag: ``H_pi`` misses the actions of at most
    ``LAG_GROWTH - 1`` of the data (25 %: a share can read a little low, never high, for
    the actions they add).  ``previous`` is an earlier estimate's ``extra``; returns H
    and the entries to put in this estimate's ``extra``.  ``log_beta_curvature`` (the
    curvature of the prior on ``u = log beta``, with ``estimate_beta``): a recompute then
    also gives the joint information's u row, ``extra["beta_coupling"]`` (P,) and
    ``extra["beta_curvature"]`` (prior included; :func:`~.ed.marginal_neg_hessian`'s ``h``, ``h_uu``).
    """
    n = float(objective.stats.n_transitions)
    H_closed = closed_form_hessian(objective, theta)
    H_closed = -0.5 * (H_closed + H_closed.T)
    prev = previous or {}
    H_pi = prev.get("action_information")
    at_n = float(prev.get("action_information_transitions", 0.0))
    at_theta = prev.get("action_information_theta")
    at_beta = float(prev.get("action_information_beta", objective.beta))
    at_gamma = float(prev.get("action_information_gamma", objective.gamma))
    reuse = (
        type(objective) is EDObjective
        and isinstance(H_pi, np.ndarray)
        and H_pi.shape == (theta.size, theta.size)
        and isinstance(at_theta, np.ndarray)
        and at_theta.shape == theta.shape
        and 0 < at_n <= n <= LAG_GROWTH * at_n
        and at_beta > 0
        and abs(float(np.log(objective.beta / at_beta))) <= LAG_LOG_BETA
        and 0 < at_gamma < 1
        and abs(logit(objective.gamma) - logit(at_gamma)) <= LAG_LOGIT_GAMMA
    )
    if reuse:
        assert isinstance(H_pi, np.ndarray) and isinstance(at_theta, np.ndarray)
        d = (theta - at_theta).reshape(-1)
        reuse = float(d @ (H_pi + H_closed) @ d) <= LAG_MOVE**2 and not near_a_flag_threshold(objective, theta, H_pi + H_closed)
    if not reuse:
        u_row: dict[str, object] = {}
        if log_beta_curvature is not None and type(objective) is EDObjective:
            J = adjoint_neg_hessian(objective, theta, log_beta=True)
            P = theta.size
            H = J[:P, :P]
            u_row = {"beta_coupling": J[:P, P].copy(), "beta_curvature": float(J[P, P] + log_beta_curvature)}
        else:
            H = adjoint_neg_hessian(objective, theta)
        H_pi, at_n, at_theta = H - H_closed, n, np.array(theta, dtype=np.float64, copy=True)
        return H, {
            "action_information": H_pi,
            "action_information_transitions": at_n,
            "action_information_theta": at_theta,
            "action_information_beta": float(objective.beta),
            "action_information_gamma": float(objective.gamma),
            "laplace_refreshed": True,
            **u_row,
        }
    assert isinstance(H_pi, np.ndarray)
    return H_pi + H_closed, {
        "action_information": H_pi,
        "action_information_transitions": at_n,
        "action_information_theta": at_theta,
        "action_information_beta": at_beta,
        "action_information_gamma": at_gamma,
        "laplace_refreshed": False,
    }
