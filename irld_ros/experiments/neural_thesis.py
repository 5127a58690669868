"""The thesis's neural IRLD algorithms (Chapters 3-4), faithfully, to measure their fault lines.

Two networks (thesis 3.2): T_theta(o|s,a) (the plain ``concat`` MLP of
:mod:`irld_ros.core.estimators.neural.nets`) and Q_phi(s,a) with a target network Q_phi- (Polyak-averaged) and
weight norm; the soft value V is the configured backup (log-sum-exp by default, 2.4).

Objective terms (rows are every (s, a) of the grid; the integral over S is a sum):

    L_T      = - sum_D log T_theta(s'|s,a)  - log p(theta)            (3.6; + the prior, as MLE)
    L_pi     = - sum_D log pi_phi(a|s),  pi_phi = softmax(beta Q_phi)   (3.7)
    delta    = Q_phi(s,a) - (R(s) + gamma sum_o T_theta(o|s,a) V_phi-(succ[s,o]))   (3.3)
    BR       = sum_{s,a} delta^2, gradient into theta and phi            (3.8)
    BR_phi   = the same with T_theta held fixed (stop-gradient)          (4.2, 4.4)
    BR_theta = the same with Q_phi and V_phi held fixed                 (4.3, 4.5)
    KL^D     = E_{(s,a) in D} [KL(T_theta || T_theta') + KL(T_theta' || T_theta)]  (4.7, bidirectional)
    hinge    = max(KL^D - epsilon, 0)                                    (4.9)
    BR^O_phihat, BR^O_theta: the policy-evaluation residuals of Q^{pi_O}    (4.15-4.18)
    L_Q      = sum_{s,a} (Q^{pi_O}(s,a) - Q_phi(s,a))^2                   (4.13)

Algorithms (:data:`THESIS_ALGORITHMS`):

- ``A.0`` (3.9): L_T + L_pi + rho BR, jointly.
- ``A.1`` (4.1): lambda_T L_T + lambda_pi L_pi + rho BR.
- ``A.2`` (4.6, Algorithm 1): lambda_T L_T + lambda_pi L_pi + rho_T(t) BR_theta + rho_pi BR_phi,
  rho_T ramped linearly from 0 (the weight schedule).
- ``B.0`` (Algorithm 2): cycles of [L_pi], [BR_theta], [L_T, BR_phi].
- ``B.1`` (KL coordinate): [L_T, BR_phi], theta' <- theta; cycles of [L_pi],
  [BR_theta + rho_KL hinge], [BR_phi]; epsilon decays geometrically from
  ``eps_start_factor`` times the data-confidence level to that level.
- ``B.LQ`` (Objective Redefinition 4): like B.1 but the dynamics follow the Q of the
  observed policy: cycles of [L_pi] (pi_O <- pi_phi), [BR^O_phihat],
  [BR^O_theta + rho_KL hinge], [L_Q + BR_phi].
- ``BR_theta`` (Fig. 4.9): theta <- MLE, phi <- converged BR_phi, then BR_theta alone.

All start as Algorithm 1 does: theta <- MLE (L_T), phi <- converged BR_phi.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..core.demos import Transitions
from ..core.dynamics import LOG_FLOOR
from ..core.errors import ParameterError
from ..core.estimators.base import Estimate, IRLDProblem, SufficientStats
from ..core.estimators.neural.bilevel import tile_mean_probs
from ..core.estimators.neural.data import StateGroups, prior_log_prob_t, prior_state_weights, transition_log_likelihood_t
from ..core.estimators.neural.names import THESIS_ALGORITHMS
from ..core.estimators.neural.nets import DTYPE, QNet, TransitionNet, clone_state_dict, resolve_device, single_thread, state_action_features
from ..core.estimators.uncertainty import Uncertainty
from ..core.planning import policy, soft_value


@dataclass(frozen=True)
class ThesisSettings:
    """Hyperparameters of the thesis algorithms (names as in the thesis)."""

    rho: float = 1.0
    """A.0 / A.1: weight of the joint Bellman residual BR (3.9, 4.1)"""
    lambda_T: float = 1.0
    """A.1 / A.2: weight of L_T (4.1); A.1 default raised to 10 by :func:`algorithm_settings`"""
    lambda_pi: float = 1.0
    """A.1 / A.2: weight of L_pi (4.1)"""
    rho_T: float = 1.0
    """A.2: final weight of BR_theta (4.6), reached by a linear schedule from 0"""
    rho_pi: float = 10.0
    """A.2: weight of BR_phi (4.6)"""
    rho_KL: float = 1000.0
    """B.1 / B.LQ: weight of the KL hinge (4.9)"""
    eps_start_factor: float = 1000.0
    """B.1 / B.LQ: epsilon starts this many times above the data-confidence level"""
    steps: int = 1500
    """A.*: steps of the joint objective"""
    cycles: int = 6
    """B.*: coordinate cycles"""
    phase_steps: int = 150
    """B.*: Adam steps per phase ("optimise to convergence")"""
    mle_steps: int = 300
    """theta <- MLE: Adam steps on L_T"""
    bellman_steps: int = 1500
    """phi <- converged BR_phi: Adam steps"""
    lr_theta: float = 3e-3
    lr_phi: float = 3e-3
    tau: float = 0.05
    """Polyak rate of the target Q-network"""
    hidden_T: int = 32
    hidden_Q: int = 64
    log_every: int = 10
    """record the training curves every this many steps"""


def algorithm_settings(algorithm: str, **overrides: Any) -> ThesisSettings:
    """Defaults per algorithm (A.1 weights L_T by 10 to match the likelihood scales)."""
    if algorithm not in THESIS_ALGORITHMS:
        raise ParameterError(f"algorithm must be one of {', '.join(THESIS_ALGORITHMS)}, got {algorithm!r}")
    base: dict[str, Any] = {"lambda_T": 10.0} if algorithm == "A.1" else {}
    return ThesisSettings(**(base | overrides))


def soft_value_t(Q: torch.Tensor, beta: float, backup: str) -> torch.Tensor:
    """V(s) of Q (S, 5) under the backup: eq. 2.3 (boltzmann), 2.4 (lse), 2.5 (mellowmax)."""
    if backup == "boltzmann":
        return (torch.softmax(beta * Q, dim=1) * Q).sum(dim=1)
    lse = torch.logsumexp(beta * Q, dim=1) / beta
    return lse if backup == "lse" else lse - float(np.log(Q.shape[1])) / beta


def bellman_residual_t(
    Q: torch.Tensor, P: torch.Tensor, V: torch.Tensor, R: torch.Tensor, succ: torch.Tensor, gamma: float
) -> torch.Tensor:
    """``delta[s, a] = Q[s, a] - (R[s] + gamma sum_o P[s, a, o] V[succ[s, o]])`` (eq. 3.3)."""
    return Q - (R[:, None] + gamma * torch.einsum("sao,so->sa", P, V[succ]))


def action_nll_t(Q: torch.Tensor, N: torch.Tensor, beta: float) -> torch.Tensor:
    """``L_pi = - sum N[s, a] log softmax(beta Q)[s, a]`` (eq. 3.7)."""
    return -(N * torch.log_softmax(beta * Q, dim=1)).sum()


def bidirectional_kl_t(P: torch.Tensor, P_ref: torch.Tensor, s: torch.Tensor, a: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """``KL^D`` (eq. 4.7, both directions) averaged over the observed (s, a) with weights n."""
    p, q = P[s, a].clamp_min(LOG_FLOOR), P_ref[s, a].clamp_min(LOG_FLOOR)
    kl = ((p - q) * (torch.log(p) - torch.log(q))).sum(dim=1)  # KL(p||q) + KL(q||p)
    return (n * kl).sum() / n.sum().clamp_min(1e-12)


def data_confidence_epsilon(groups: StateGroups) -> float:
    """Data-confidence level of the KL ball: (free outcome parameters seen) / (2 N).

    The expected KL between an MLE over N samples and the truth is about d / (2N) for
    d free parameters (the chi-square asymptotics), here d = 4 per observed (s, a).
    """
    seen = np.unique(groups.s * 5 + groups.a).size
    return 4.0 * seen / (2.0 * max(groups.n_transitions, 1.0))


@dataclass
class Curves:
    """Training curves: one row per logged step (CleanRL-style namespaced keys)."""

    rows: list[dict[str, float]] = field(default_factory=list)
    phases: list[tuple[int, str]] = field(default_factory=list)


class ThesisIRLD:
    """State of one thesis-algorithm run: networks, data tensors, optimiser phases.

    The maths is in the module's pure functions; this class only owns the networks
    and the step counter.
    """

    def __init__(
        self,
        problem: IRLDProblem,
        data: Transitions,
        settings: ThesisSettings,
        monitor: Callable[[np.ndarray], dict[str, float]] | None = None,
    ) -> None:
        c = problem.config
        self.problem, self.settings, self.monitor = problem, settings, monitor
        self.device = resolve_device(c.device)
        dev = self.device
        self.stats = SufficientStats.from_transitions(problem.tile_map, data)
        self.groups = StateGroups.from_transitions(problem.tile_map, data)
        self.x = torch.as_tensor(state_action_features(problem.tile_map), dtype=DTYPE, device=dev)
        self.row_tile = torch.as_tensor(np.repeat(problem.tile, 5), device=dev)
        self.R = torch.as_tensor(problem.R, dtype=DTYPE, device=dev)
        self.succ = torch.tensor(problem.succ, device=dev)  # a copy: the map keeps its table read-only
        self.N = torch.as_tensor(self.groups.action_counts, dtype=DTYPE, device=dev)
        self.prior_w = prior_state_weights(problem)
        self.gs = torch.as_tensor(self.groups.s, device=dev)
        self.ga = torch.as_tensor(self.groups.a, device=dev)
        self.gn = torch.as_tensor(self.groups.count, dtype=DTYPE, device=dev)
        torch.manual_seed(c.seed)
        F = self.x.shape[1]
        q_scale = float(np.max(np.abs(problem.R))) / (1.0 - c.gamma) or 1.0
        self.T = TransitionNet(F, problem.tile_map.n_tile_types, hidden=settings.hidden_T, architecture="concat").to(dev)
        self.Qnet = QNet(F, hidden=settings.hidden_Q, q_scale=q_scale).to(dev)
        self.Qtarget = copy.deepcopy(self.Qnet).requires_grad_(False)
        self.Qhat = copy.deepcopy(self.Qnet)  # Q^{pi_O} (eq. 4.14), used by B.LQ
        self.Qhat_target = copy.deepcopy(self.Qnet).requires_grad_(False)
        self.P_ref: torch.Tensor | None = None  # T_theta' (eq. 4.7)
        self.pi_O: torch.Tensor | None = None  # observed policy (eq. 4.10)
        self.epsilon = float("inf")
        self.step = 0
        self.curves = Curves()

    # ------------------------------------------------------------------ terms
    def P(self) -> torch.Tensor:
        """T_theta per state: (S, 5, 5)."""
        return torch.softmax(self.T(self.x, self.row_tile), dim=-1).reshape(-1, 5, 5)

    def Q(self, net: QNet | None = None) -> torch.Tensor:
        """Q_phi (or another Q network) on every (s, a): (S, 5)."""
        return (net or self.Qnet)(self.x).reshape(-1, 5)

    def terms(self, names: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """The named objective terms (module docstring) at the current networks."""
        c = self.problem.config
        P = self.P()
        Q = self.Q()
        out: dict[str, torch.Tensor] = {}
        for name in names:
            if name == "L_T":
                out[name] = -(transition_log_likelihood_t(P, self.groups) + prior_log_prob_t(P, self.problem, self.prior_w))
            elif name == "L_pi":
                out[name] = action_nll_t(Q, self.N, c.beta)
            elif name == "BR":
                V = soft_value_t(self.Q(self.Qtarget), c.beta, c.backup)
                out[name] = (bellman_residual_t(Q, P, V, self.R, self.succ, c.gamma) ** 2).sum()
            elif name == "BR_phi":
                V = soft_value_t(self.Q(self.Qtarget), c.beta, c.backup)
                out[name] = (bellman_residual_t(Q, P.detach(), V, self.R, self.succ, c.gamma) ** 2).sum()
            elif name == "BR_theta":
                Qd = Q.detach()
                out[name] = (bellman_residual_t(Qd, P, soft_value_t(Qd, c.beta, c.backup), self.R, self.succ, c.gamma) ** 2).sum()
            elif name == "KL":
                assert self.P_ref is not None
                kl = bidirectional_kl_t(P, self.P_ref, self.gs, self.ga, self.gn)
                out[name] = self.settings.rho_KL * torch.clamp(kl - self.epsilon, min=0.0)
            elif name in ("BR_O_phihat", "BR_O_theta"):
                assert self.pi_O is not None
                if name == "BR_O_phihat":  # eq. 4.15: T fixed, V^{pi_O} from the target copy of Q_hat
                    Qh = self.Q(self.Qhat)
                    Vo = (self.pi_O * self.Q(self.Qhat_target)).sum(dim=1)
                    out[name] = (bellman_residual_t(Qh, P.detach(), Vo, self.R, self.succ, c.gamma) ** 2).sum()
                else:  # eq. 4.16: Q_hat fixed, gradient into theta
                    Qh = self.Q(self.Qhat).detach()
                    Vo = (self.pi_O * Qh).sum(dim=1)
                    out[name] = (bellman_residual_t(Qh, P, Vo, self.R, self.succ, c.gamma) ** 2).sum()
            elif name == "L_Q":
                out[name] = ((self.Q(self.Qhat).detach() - Q) ** 2).sum()  # eq. 4.13
            else:
                raise ParameterError(f"unknown objective term {name!r}")
        return out

    # ------------------------------------------------------------------ phases
    def run_phase(self, label: str, weights: dict[str, float | Callable[[float], float]], steps: int) -> None:
        """Adam on ``sum_i w_i term_i`` for ``steps`` steps, updating only the networks the terms reach.

        A weight may be a function of the phase progress in [0, 1] (a weight schedule).
        """
        s = self.settings
        nets: dict[str, tuple[torch.nn.Module, float]] = {}
        for name in weights:
            if name in ("L_T", "BR_theta", "KL", "BR_O_theta", "BR"):
                nets["theta"] = (self.T, s.lr_theta)
            if name in ("L_pi", "BR_phi", "L_Q", "BR"):
                nets["phi"] = (self.Qnet, s.lr_phi)
            if name == "BR_O_phihat":
                nets["phihat"] = (self.Qhat, s.lr_phi)
        opts = [torch.optim.Adam(m.parameters(), lr=lr) for m, lr in nets.values()]
        self.curves.phases.append((self.step, label))
        for i in range(steps):
            progress = i / max(steps - 1, 1)
            for o in opts:
                o.zero_grad()
            vals = self.terms(tuple(weights))
            loss = sum(float(w(progress) if callable(w) else w) * vals[n] for n, w in weights.items())
            assert isinstance(loss, torch.Tensor)
            loss.backward()
            for o in opts:
                o.step()
            self._update_targets(weights)
            if self.step % s.log_every == 0:
                self.log(label)
            self.step += 1

    def _update_targets(self, weights: dict[str, Any]) -> None:
        tau = self.settings.tau
        with torch.no_grad():
            if "BR_phi" in weights or "BR" in weights:
                for pt, p in zip(self.Qtarget.parameters(), self.Qnet.parameters()):
                    pt.mul_(1 - tau).add_(tau * p)
            if "BR_O_phihat" in weights:
                for pt, p in zip(self.Qhat_target.parameters(), self.Qhat.parameters()):
                    pt.mul_(1 - tau).add_(tau * p)

    def log(self, label: str) -> None:
        """Append one curve row: the terms, and the monitor's metrics on the tile-mean dynamics."""
        with torch.no_grad():
            vals = self.terms(("L_T", "L_pi", "BR", "BR_theta"))
            row = {"step": float(self.step), **{f"losses/{k}": float(v) for k, v in vals.items()}}
            row["losses/L_T_only"] = float(-transition_log_likelihood_t(self.P(), self.groups))
            if self.monitor is not None:
                row |= {f"charts/{k}": v for k, v in self.monitor(self.tile_probs()).items()}
        self.curves.rows.append(row)

    def tile_probs(self) -> np.ndarray:
        """Per-tile-type mean of T_theta's per-state outcome probabilities (K, 5, 5)."""
        with torch.no_grad():
            P = self.P().cpu().numpy()
        return tile_mean_probs(P, self.problem.tile, self.problem.prior.mean)

    def snapshot_reference(self) -> None:
        """theta' <- theta (the KL anchor of eq. 4.7)."""
        with torch.no_grad():
            self.P_ref = self.P().detach().clone()

    # ------------------------------------------------------------------ algorithms
    def initialise(self) -> None:
        """Algorithm 1/2, lines 2-3: theta <- MLE(T_theta | tau); phi <- converged BR_phi."""
        self.run_phase("theta<-MLE [L_T]", {"L_T": 1.0}, self.settings.mle_steps)
        with torch.no_grad():
            self.Qtarget.load_state_dict(self.Qnet.state_dict())
        self.run_phase("phi<-BR_phi", {"BR_phi": 1.0}, self.settings.bellman_steps)

    def run(self, algorithm: str) -> None:
        """Run one of :data:`THESIS_ALGORITHMS` (module docstring)."""
        s = self.settings
        self.initialise()
        if algorithm == "A.0":
            self.run_phase("A.0", {"L_T": 1.0, "L_pi": 1.0, "BR": s.rho}, s.steps)
        elif algorithm == "A.1":
            self.run_phase("A.1", {"L_T": s.lambda_T, "L_pi": s.lambda_pi, "BR": s.rho}, s.steps)
        elif algorithm == "A.2":
            rho_T = s.rho_T
            self.run_phase("A.2", {"L_T": s.lambda_T, "L_pi": s.lambda_pi, "BR_theta": lambda u: rho_T * u, "BR_phi": s.rho_pi}, s.steps)
        elif algorithm == "B.0":
            for _ in range(s.cycles):
                self.run_phase("[L_pi]", {"L_pi": 1.0}, s.phase_steps)
                self.run_phase("[BR_theta]", {"BR_theta": 1.0}, s.phase_steps)
                self.run_phase("[L_T, BR_phi]", {"L_T": 1.0, "BR_phi": 1.0}, s.phase_steps)
        elif algorithm in ("B.1", "B.LQ"):
            self.run_phase("[L_T, BR_phi]", {"L_T": 1.0, "BR_phi": 1.0}, s.phase_steps)
            self.snapshot_reference()
            eps0 = data_confidence_epsilon(self.groups)
            if algorithm == "B.LQ":
                self.Qhat.load_state_dict(self.Qnet.state_dict())
                self.Qhat_target.load_state_dict(self.Qnet.state_dict())
            for i in range(s.cycles):
                self.epsilon = eps0 * s.eps_start_factor ** (1.0 - i / max(s.cycles - 1, 1))
                self.run_phase("[L_pi]", {"L_pi": 1.0}, s.phase_steps)
                if algorithm == "B.1":
                    self.run_phase("[BR_theta, KL]", {"BR_theta": 1.0, "KL": 1.0}, s.phase_steps)
                    self.run_phase("[BR_phi]", {"BR_phi": 1.0}, s.phase_steps)
                else:
                    with torch.no_grad():
                        self.pi_O = torch.softmax(self.problem.config.beta * self.Q(), dim=1).detach()  # eq. 4.10
                    self.run_phase("[BR^O_phihat]", {"BR_O_phihat": 1.0}, s.phase_steps)
                    self.run_phase("[BR^O_theta, KL]", {"BR_O_theta": 1.0, "KL": 1.0}, s.phase_steps)
                    self.run_phase("[L_Q, BR_phi]", {"L_Q": 1.0, "BR_phi": 1.0}, s.phase_steps)
        elif algorithm == "BR_theta":
            self.run_phase("[BR_theta]", {"BR_theta": 1.0}, s.steps)
        else:
            raise ParameterError(f"algorithm must be one of {', '.join(THESIS_ALGORITHMS)}, got {algorithm!r}")
        self.log("end")


def transition_information_share(problem: IRLDProblem, groups: StateGroups) -> np.ndarray:
    """Share of each tile type's information that comes from observed transitions.

    ``mean_a n[k, a] / (n[k, a] + c)`` with n the transition counts and c the prior's
    pseudo-counts; behaviour-based information is not assessed by the thesis methods.
    """
    K = problem.tile_map.n_tile_types
    n = np.zeros((K, 5))
    np.add.at(n, (problem.tile[groups.s], groups.a), groups.count)
    c = max(problem.prior.strength, 1e-12)
    return (n / (n + c)).mean(axis=1)


class ThesisEstimator:
    """One thesis algorithm behind the common ``fit`` interface (name ``neural-<algorithm>``).

    The Estimate's Q / V / pi are the learned Q_phi (what these methods produce), not a
    value iteration under the learned dynamics.
    """

    def __init__(
        self, algorithm: str, settings: ThesisSettings | None = None, monitor: Callable[[np.ndarray], dict[str, float]] | None = None
    ) -> None:
        self.algorithm = algorithm
        self.settings = settings or algorithm_settings(algorithm)
        self.monitor = monitor
        self.name = f"neural-{algorithm}"

    def fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None = None) -> Estimate:
        """Run the algorithm from theta <- MLE (``warm_start`` restores both networks if given)."""
        with single_thread():
            return self._fit(problem, data, warm_start)

    def _fit(self, problem: IRLDProblem, data: Transitions, warm_start: Estimate | None) -> Estimate:
        t0 = time.perf_counter()
        run = ThesisIRLD(problem, data, self.settings, self.monitor)
        if warm_start is not None and "state_dict" in warm_start.extra and "q_state_dict" in warm_start.extra:
            run.T.load_state_dict(warm_start.extra["state_dict"])
            run.Qnet.load_state_dict(warm_start.extra["q_state_dict"])
        run.run(self.algorithm)
        c = problem.config
        probs = run.tile_probs()
        with torch.no_grad():
            Q = run.Q().cpu().numpy()
            terms = {k: float(v) for k, v in run.terms(("L_T", "L_pi", "BR")).items()}
            l_T = float(transition_log_likelihood_t(run.P(), run.groups))
        V = soft_value(Q, c.beta, c.backup)
        pi = policy(Q, c.beta)
        share = transition_information_share(problem, run.groups)
        ll = {"action": -terms["L_pi"], "transition": l_T, "prior": -terms["L_T"] - l_T, "bellman_residual": terms["BR"]}
        ll["total"] = ll["action"] + ll["transition"] + ll["prior"]
        return Estimate.from_fit(
            self.name,
            problem,
            probs=probs,
            uncertainty=Uncertainty(np.full(probs.shape, np.nan), share),
            reward=problem.R,
            Q=Q,
            V=V,
            pi=pi,
            log_likelihood=ll,
            iterations=run.step,
            converged=True,
            t0=t0,
            message=f"{self.algorithm}: {run.step} Adam steps",
            extra={
                "state_dict": clone_state_dict(run.T),
                "q_state_dict": clone_state_dict(run.Qnet),
                "curves": run.curves.rows,
                "phases": run.curves.phases,
            },
        )
