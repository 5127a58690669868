"""The ED / SERD log-likelihood (eq. 2.9-2.10) and its exact gradient (eq. 2.12-2.14).

    J(theta) = sum_{(s,a)} log pi_theta(a | s)          "action"      (L_pi, eq. 3.7)
             + sum_{(s,a,s')} log T_theta(s' | s, a)    "transition"  (L_T, eq. 3.6)
             + log p(theta)                              "prior"  (Dirichlet, plus :mod:`.pooling`)

pi_theta comes from the soft Bellman fixed point under T_theta, so dJ/dtheta goes
through Q* by the adjoint of :mod:`irld_ros.core.implicit`.

The rationality beta enters twice: in the policy ``pi = softmax(beta Q*)`` and in the
backup that defines Q*.  With the same adjoint ``nu`` ((I - gamma P_w)^T nu = c), its
exact derivative is

    dJ/dbeta = sum_{s,a} N[s,a] (Q*[s,a] - E_pi Q*[s])  +  gamma * sum_s nu[s] dB/dbeta[s]

where ``dB/dbeta`` is the derivative of the backup at fixed Q: ``(E_pi Q - V) / beta``
for log-sum-exp (2.4) and mellowmax (2.5), ``Var_pi(Q)`` for the Boltzmann backup (2.3)
(:func:`backup_beta_derivative`).  A perturbation b of the value equation
``V = B(Q) + b`` moves J by ``gamma nu^T b``, as a reward perturbation moves it by
``sum_a lambda``.

The discount gamma enters the Bellman equation (2.8) alone, as a perturbation
``dQ = (P V) dgamma`` of every ``Q[s, a]``; with the adjoint ``lambda = dJ/dQ`` of eq. 2.13,

    dJ/dgamma = sum_{s,a} lambda[s, a] (P_a V)[s] = sum_{k,a,o} (dJ/dp)[k, a, o] p[k, a, o] / gamma

(eq. 2.13's ``dJ/dp`` is ``gamma sum lambda V(succ)``), free once the adjoint is solved.

Cost of one evaluation (value + exact gradient): one warm-started Newton solve of the
soft Bellman equation (usually one or two sparse solves near the optimum) and one sparse
adjoint solve, all in the tile-grouped layout of :class:`~irld_ros.core.planning.BellmanKernel`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ..dynamics import LOG_FLOOR, outcome_probs
from ..gridworld import derived
from ..implicit import AdjointResult, KernelAdjoint, adjoint_in_layout, forward_value_sensitivities, softmax_backward
from ..planning import BellmanKernel, KernelSolution, SoftVIResult, StateLayout, solve_kernel
from .base import IRLDProblem, SufficientStats
from .pooling import pooling_log_prior
from .uncertainty import logit_hessian


def transition_log_likelihood(probs: np.ndarray, stats: SufficientStats) -> tuple[float, np.ndarray]:
    """``L_T = sum_g n_g log sum_{o in mask_g} p[k_g, a_g, o]`` and dL_T/dtheta (K, 5, 5).

    Outcomes that reach the same cell (walls) are summed, so T_theta(s'|s,a) is exact.
    """
    grad = np.zeros_like(probs)
    if stats.group_count.size == 0:
        return 0.0, grad
    p = probs[stats.group_k, stats.group_a]  # (G, O)
    q = np.sum(p * stats.group_mask, axis=1)
    value = float(np.sum(stats.group_count * np.log(np.maximum(q, LOG_FLOOR))))
    # d log q / d theta_o = mask_o p_o / q - p_o  (softmax chain rule)
    g = stats.group_count[:, None] * (stats.group_mask * p / np.maximum(q, LOG_FLOOR)[:, None] - p)
    np.add.at(grad, (stats.group_k, stats.group_a), g)
    return value, grad


def action_log_likelihood(pi: np.ndarray, stats: SufficientStats, beta: float) -> tuple[float, np.ndarray]:
    """``L_pi = sum_{s,a} N[s,a] log pi(a|s)`` and ``g_Q = dL_pi/dQ`` (eq. 2.12).

    ``d log pi(a|s) / dQ(s, b) = beta * (1[a = b] - pi(b|s))``, so
    ``g_Q[s, b] = beta * (N[s, b] - N[s] pi(b|s))``.
    """
    N = stats.action_counts
    value = float(np.sum(N * np.log(np.maximum(pi, 1e-300))))
    g_Q = beta * (N - N.sum(axis=1, keepdims=True) * pi)
    return value, g_Q


def backup_beta_derivative(Q: np.ndarray, V: np.ndarray, pi: np.ndarray, beta: float, backup: str) -> np.ndarray:
    """``dB/dbeta[i]`` of the soft backup at fixed action-major ``Q[a, i]`` (module docstring); (S,)."""
    mean_Q = np.einsum("as,as->s", pi, Q)
    if backup == "boltzmann":
        return np.einsum("as,as->s", pi, Q * Q) - mean_Q**2
    return (mean_Q - V) / beta


@dataclass
class ObjectiveValue:
    """J and its gradients at one theta (and reward); ``grad_beta`` = dJ/dbeta, ``grad_gamma`` = dJ/dgamma.

    ``solution`` and ``kernel_adjoint`` are in the kernel's layout; :attr:`vi` and
    :attr:`adjoint` are the same in state order, converted on first use (an L-BFGS
    evaluation needs neither).
    """

    value: float
    terms: dict[str, float]
    grad_theta: np.ndarray
    grad_R: np.ndarray | None
    solution: KernelSolution
    kernel: BellmanKernel
    kernel_adjoint: KernelAdjoint | None
    grad_beta: float = float("nan")
    grad_gamma: float = float("nan")

    @cached_property
    def vi(self) -> SoftVIResult:
        """The soft Bellman fixed point in state order."""
        return self.solution.in_states(self.kernel)

    @cached_property
    def adjoint(self) -> AdjointResult | None:
        """The adjoint in state order (None without a gradient)."""
        adj, kernel = self.kernel_adjoint, self.kernel
        if adj is None:
            return None
        return AdjointResult(adj.grad_p, kernel.to_states(adj.grad_R), kernel.to_states(adj.lam), kernel.to_states(adj.nu), adj.iterations)


PROBE_VI_TOL = 1e-12
"""Soft VI tolerance of the finite-difference Hessian's base point and probes (raised to
1000 ulps of max |V| where that is larger, and capped at PROBE_MAX_BACKUPS backups, so a
tolerance at the edge of float64 cannot stall)."""
PROBE_MAX_BACKUPS = 60
PROBE_ADJOINT_RTOL = 1e-13
"""Adjoint relative residual of the finite-difference Hessian's base point and probes."""


def state_layout(problem: IRLDProblem) -> StateLayout:
    """The solver's state layout of the problem's map (states grouped by tile type), built
    once per map object (:func:`~irld_ros.core.gridworld.derived`) with the structures it
    caches (the system's ELL form and its transpose): a warm update of the same map
    builds none of them again."""
    return derived(
        problem.tile_map,
        "state_layout",
        lambda: StateLayout.from_groups(problem.tile, problem.succ, problem.tile_map.n_tile_types),
    )


def probe_tolerance(vi_tol: float, V_scale: float, gamma: float) -> float:
    """The soft VI tolerance of a probe: :data:`PROBE_VI_TOL`, raised to 1000 ulps of the value
    scale ``V_scale`` through the bound ``gamma / (1 - gamma)``, never looser than ``vi_tol``."""
    return min(vi_tol, max(PROBE_VI_TOL, 1e3 * np.finfo(float).eps * V_scale * gamma / (1.0 - gamma)))


class EDObjective:
    """J(theta[, R]) for fixed data, warm-starting Q* and the adjoint between calls.

    The object owns the warm-start state (V* and nu of the last call, in the kernel's
    layout) and the state layout, built once; its maths is in the pure functions above
    and in :func:`~irld_ros.core.implicit.adjoint_in_layout`.  With ``config.device``
    "torch-cpu" or "cuda" the soft Bellman solve and the adjoint run in torch on that device
    (:attr:`torch`, a :class:`~irld_ros.core.planning_torch.TorchPlanner`, numpy in and out);
    a call with a preconditioner (a probe of :meth:`neg_hessian`) stays numpy.

    Attributes:
        beta: the rationality of an evaluation that names none (``config.beta`` at first).
        gamma: the discount of an evaluation that names none (``config.gamma`` at first).
        Q: (S, A) Q* of the last evaluation (state order), or the warm start given.
        evaluations: calls so far; backups, krylov_iterations: work done so far.
        torch: the torch path's planner, None on device "cpu".
    """

    def __init__(
        self,
        problem: IRLDProblem,
        stats: SufficientStats,
        *,
        Q0: np.ndarray | None = None,
        Q0_beta: float | None = None,
        V0: np.ndarray | None = None,
    ) -> None:
        self.problem = problem
        self.stats = stats
        self.beta = float(problem.config.beta)
        self.gamma = float(problem.config.gamma)
        self._Q = Q0
        self._last: ObjectiveValue | None = None
        self.evaluations = 0
        self.backups = 0
        self.krylov_iterations = 0
        self.layout = state_layout(problem)
        order = self.layout.order
        self._N_data = np.ascontiguousarray(stats.action_counts[order].T)  # (A, S) layout order
        self._N, self._N_s = self._N_data, self._N_data.sum(axis=0)
        self._R_default = np.asarray(problem.R, dtype=np.float64)[order]
        self._V: np.ndarray | None = None
        self._nu: np.ndarray | None = None
        self.torch: Any = None
        if problem.config.device != "cpu":
            from ..planning_torch import TorchPlanner

            self.torch = TorchPlanner(self.layout, problem.config.device)
        if Q0 is not None and V0 is not None and np.shape(V0) == (problem.tile_map.n_states,):
            self._V = np.asarray(V0, dtype=np.float64)[order]  # Q0's soft value, given
        elif Q0 is not None:
            from ..planning import soft_value

            beta0 = problem.config.beta if Q0_beta is None else Q0_beta  # the beta Q0 was solved at: its V is the fixed point's
            self._V = soft_value(np.asarray(Q0, dtype=np.float64), beta0, problem.config.backup)[order]

    @property
    def Q(self) -> np.ndarray | None:
        """(S, A) Q* of the last evaluation that moved the warm start (state order), or the warm start given."""
        if self._last is not None:
            self._Q, self._last = self._last.vi.Q, None
        return self._Q

    @Q.setter
    def Q(self, Q: np.ndarray | None) -> None:
        self._Q, self._last = Q, None

    @property
    def nu(self) -> np.ndarray | None:
        """(S,) the reduced adjoint of the last evaluation that moved the warm start (state
        order), where its next adjoint solve starts; None before one."""
        return None if self._nu is None else self._nu[self.layout.rank]

    @nu.setter
    def nu(self, nu: np.ndarray | None) -> None:
        self._nu = None if nu is None else np.asarray(nu, dtype=np.float64)[self.layout.order]

    def _set_counts(self, N_hat: np.ndarray | None) -> None:
        """Action counts N of the action likelihood: the observed ones, plus ``N_hat`` (S, A),
        posterior counts of actions the data do not show (latent actions, hidden goals)."""
        N = self._N_data if N_hat is None else self._N_data + np.ascontiguousarray(N_hat[self.layout.order].T)
        self._N, self._N_s = N, N.sum(axis=0)

    def _with_posterior_counts(
        self, theta: np.ndarray, R: np.ndarray | None, N_hat: np.ndarray, options: dict[str, Any], first: ObjectiveValue
    ) -> ObjectiveValue:
        """The ED value and exact gradient with the action counts ``N + N_hat`` (posterior counts
        of what the data do not show), solved from ``first``'s fixed point (the evaluation
        that gave ``N_hat``; the counts do not change the soft Bellman equation, so its solve
        starts converged, whether or not ``first`` moved the warm start), with ``N_hat``'s own
        ``log pi`` term taken out of the action term: the gradient of a marginal likelihood by
        Fisher's identity, whose value the caller adds.  Counts as no extra evaluation."""
        options = {**options, "V0": first.solution.V}
        self._set_counts(N_hat)
        try:
            out = EDObjective.__call__(self, theta, R, need_grad=True, **options)
        finally:
            self._set_counts(None)
        self.evaluations -= 1
        out.terms["action"] -= float(np.sum(N_hat * np.log(np.maximum(out.vi.pi, 1e-300))))
        return out

    def kernel(self, probs: np.ndarray, gamma: float | None = None) -> BellmanKernel:
        """The Bellman kernel of outcome probabilities ``probs`` (K, 5, 5) on this map at discount
        ``gamma`` (None: :attr:`gamma`)."""
        c = self.problem.config
        return BellmanKernel(self.layout, probs, self.problem.R, self.gamma if gamma is None else float(gamma), kernels=c.kernels)

    def neg_hessian(self, theta: np.ndarray, R: np.ndarray | None = None, *, step: float = 1e-6) -> np.ndarray:
        """Observed information ``-d^2 J / d theta^2`` (P, P) by finite differences of the
        exact gradient (:func:`~.uncertainty.logit_hessian`, ``K * 20 + 1`` gradients).

        Each probe ``theta + h e_j`` starts from the first-order prediction
        ``V* + h dV*/dtheta_j`` (forward mode, one shared sparse LU for all j), so its
        soft Bellman solve starts within O(h^2) of its fixed point, and its Newton and
        adjoint solves are preconditioned by the same LU, converging in one or two
        iterations.  A probe then costs a few backups and triangular solves instead of
        two Newton steps and a full Krylov solve.  The base point and the probes are
        solved to ``PROBE_VI_TOL`` / ``PROBE_ADJOINT_RTOL``, far below the change
        ``h * H`` that the differences resolve.
        """
        c = self.problem.config
        out = self(theta, R)
        V_scale = float(np.max(np.abs(out.vi.V)))
        tol = probe_tolerance(c.vi_tol, V_scale, self.gamma)
        out = self(theta, R, vi_tol=tol, adjoint_rtol=PROBE_ADJOINT_RTOL, vi_max_iter=PROBE_MAX_BACKUPS)
        kernel = self.kernel(outcome_probs(theta))
        assert self._V is not None
        V_star = self._V
        Q_star = kernel.q_values(V_star, None if R is None else np.asarray(R, dtype=np.float64)[self.layout.order])
        V_soft, pi_star = kernel.soft(Q_star, self.beta, c.backup)
        fwd = forward_value_sensitivities(kernel, Q=Q_star, V=V_soft, pi=pi_star, beta=self.beta, backup=c.backup)
        x0 = theta.reshape(-1)

        def grad(t: np.ndarray) -> np.ndarray:
            dx = t.reshape(-1) - x0
            j = int(np.argmax(np.abs(dx)))
            V0 = V_star + dx[j] * fwd.dV[:, j]
            return self(
                t,
                R,
                update_warm_start=False,
                V0=V0,
                vi_precond=fwd.solve,
                adjoint_precond=fwd.solve_t,
                vi_tol=tol,
                adjoint_rtol=PROBE_ADJOINT_RTOL,
                vi_max_iter=PROBE_MAX_BACKUPS,
            ).grad_theta

        return -logit_hessian(grad, theta, step=step, g0=out.grad_theta)

    def __call__(
        self,
        theta: np.ndarray,
        R: np.ndarray | None = None,
        *,
        need_grad: bool = True,
        update_warm_start: bool = True,
        V0: np.ndarray | None = None,
        vi_precond: Callable[[np.ndarray], np.ndarray] | None = None,
        adjoint_precond: Callable[[np.ndarray], np.ndarray] | None = None,
        vi_tol: float | None = None,
        adjoint_rtol: float = 1e-11,
        vi_max_iter: int = 100_000,
        beta: float | None = None,
        gamma: float | None = None,
    ) -> ObjectiveValue:
        """Evaluate J (eq. 2.10 + log prior) and, if asked, its exact gradient (in theta,
        the reward, beta and gamma).

        ``beta`` None is :attr:`beta`, ``gamma`` None :attr:`gamma`.
        ``update_warm_start=False`` evaluates without moving the warm start (used for
        finite-difference probes around the optimum); ``V0`` (layout order) overrides
        the warm start of the soft Bellman solve, ``vi_precond`` / ``adjoint_precond``
        precondition its Newton and adjoint solves, and ``vi_tol`` / ``adjoint_rtol``
        tighten them (see :meth:`neg_hessian`).
        """
        pb, c = self.problem, self.problem.config
        beta = self.beta if beta is None else float(beta)
        gamma = self.gamma if gamma is None else float(gamma)
        self.evaluations += 1
        probs = outcome_probs(theta)
        l_T, g_T = transition_log_likelihood(probs, self.stats)
        l_pool, g_pool = pooling_log_prior(theta, c.pooling_strength)
        l_prior = pb.prior.log_prob(probs) + l_pool  # Dirichlet + partial pooling (:mod:`.pooling`)
        g_prior = pb.prior.grad_logits(probs) + g_pool
        kernel = self.kernel(probs, gamma)
        R_layout = None if R is None else np.asarray(R, dtype=np.float64)[self.layout.order]
        torch_path = self.torch is not None and vi_precond is None and adjoint_precond is None  # preconditioned probes stay numpy
        sol = (self.torch.solve_kernel if torch_path else solve_kernel)(
            kernel,
            beta=beta,
            backup=c.backup,
            tol=c.vi_tol if vi_tol is None else vi_tol,
            max_iter=vi_max_iter,
            V0=self._V if V0 is None else V0,
            R=R_layout,
            precond=vi_precond,
        )
        self.backups += sol.backups
        self.krylov_iterations += sol.krylov_iterations
        if update_warm_start:
            self._V = sol.V
        # L_pi = sum N log pi;  dL_pi/dQ(s, b) = beta (N[s, b] - N[s] pi(b|s))   (eq. 2.12)
        l_pi = float(np.sum(self._N * np.log(np.maximum(sol.pi, 1e-300))))
        terms = {"transition": l_T, "prior": l_prior, "action": l_pi}
        grad = g_T + g_prior
        grad_R = None
        adj = None
        grad_beta = grad_gamma = float("nan")
        if need_grad:
            g_Q = beta * (self._N - self._N_s * sol.pi)
            adj = (self.torch.adjoint_in_layout if torch_path else adjoint_in_layout)(
                kernel,
                Q=sol.Q,
                V=sol.V,
                pi=sol.pi,
                g_Q=g_Q,
                beta=beta,
                backup=c.backup,
                nu0=self._nu,
                precond_t=adjoint_precond,
                rtol=adjoint_rtol,
            )
            self.krylov_iterations += adj.iterations
            if update_warm_start:
                self._nu = adj.nu
            grad = grad + softmax_backward(probs, adj.grad_p)
            grad_R = kernel.to_states(adj.grad_R)
            # dJ/dbeta = sum N (Q - E_pi Q) + gamma nu^T dB/dbeta   (module docstring)
            mean_Q = np.einsum("as,as->s", sol.pi, sol.Q)
            direct = float(np.sum(self._N * (sol.Q - mean_Q)))
            grad_beta = direct + gamma * float(adj.nu @ backup_beta_derivative(sol.Q, sol.V, sol.pi, beta, c.backup))
            # dJ/dgamma = sum dJ/dp * p / gamma   (module docstring)
            grad_gamma = float(np.sum(adj.grad_p * probs)) / gamma
        terms["total"] = terms["action"] + terms["transition"] + terms["prior"]
        out = ObjectiveValue(terms["total"], terms, grad, grad_R, sol, kernel, adj, grad_beta, grad_gamma)
        if update_warm_start:
            self._last = out
        return out
