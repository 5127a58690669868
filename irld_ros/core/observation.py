"""Noisy poses: an episode's cells as a hidden Markov chain, and EM over the dynamics.

Observation model: the person in cell s is seen at the pose ``y = centre(s) + e``,
``e ~ N(0, pose_noise_std^2 I)`` (metres).  The cells s_0..s_L of an episode are a
Markov chain with ``P(s_{t+1} | s_t) = T_theta(s_{t+1} | s_t, a_t)`` where the action
a_t is observed, and ``sum_a pi_theta(a | s_t) T_theta(s_{t+1} | s_t, a)`` where it is
not (:mod:`irld_ros.core.estimators.latent`); an observed action also weighs its cell by
``pi_theta(a_t | s_t)`` (the complete-data likelihood of eq. 2.10).  The candidate cells of a pose are those
within ``CANDIDATE_RADIUS`` standard deviations of it (at least the nearest cell), so
forward-backward costs O(L C^2) for C candidates per pose.

:func:`expected_transitions` is the E-step: the posterior ``xi_t(s, s')`` of each
consecutive pair of cells, as weighted transitions (s, a_t, s') that any estimator
taking :class:`~irld_ros.core.demos.Transitions` weights fits (the M-step).
:func:`fit_with_pose_noise` alternates the two from the nearest-cell fit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .demos import UNOBSERVED_ACTION, Transitions
from .dynamics import state_outcome_probs
from .errors import ParameterError
from .geometry import GridGeometry
from .gridworld import TileMap, successors

if TYPE_CHECKING:
    from .estimators.base import Estimate, Estimator, IRLDProblem

CANDIDATE_RADIUS = 4.0
"""Cells whose centre is within this many pose_noise_std of a pose are its candidates."""
MIN_WEIGHT = 1e-3
"""Posterior pair weights below this are left out of the expected transitions."""
MOVE_FLOOR = 1e-12
"""Added to every candidate pair's move probability, so that a pose beyond the candidate
radius of its true cell (or a move the current dynamics call impossible) cannot break the chain."""


@dataclass
class NoisyEpisode:
    """One episode of observed poses: ``points`` (L + 1, 2) map-frame (x, y) in metres and
    ``actions`` (L,) the intended action of each step (-1: not observed)."""

    points: np.ndarray
    actions: np.ndarray


def candidates(point: np.ndarray, geometry: GridGeometry, tile_map: TileMap, std: float) -> tuple[np.ndarray, np.ndarray]:
    """The candidate states of one pose and ``log N(point; centre(s), std^2 I)`` of each (up to a constant)."""
    H, W = tile_map.shape
    res = geometry.resolution
    col = (float(point[0]) - geometry.origin_x) / res
    row_from_bottom = (float(point[1]) - geometry.origin_y) / res
    reach = max(1, int(np.ceil(CANDIDATE_RADIUS * std / res)))
    r0, c0 = H - 1 - int(np.floor(row_from_bottom)), int(np.floor(col))
    rows = np.arange(r0 - reach, r0 + reach + 1)
    cols = np.arange(c0 - reach, c0 + reach + 1)
    rr, cc = np.meshgrid(rows[(rows >= 0) & (rows < H)], cols[(cols >= 0) & (cols < W)], indexing="ij")
    rr, cc = rr.reshape(-1), cc.reshape(-1)
    cx = geometry.origin_x + (cc + 0.5) * res
    cy = geometry.origin_y + (H - 1 - rr + 0.5) * res
    d2 = (cx - point[0]) ** 2 + (cy - point[1]) ** 2
    keep = d2 <= max((CANDIDATE_RADIUS * std) ** 2, float(np.min(d2)) if d2.size else 0.0)
    states = rr[keep] * W + cc[keep]
    return states.astype(np.int64), -0.5 * d2[keep] / std**2


def forward_backward(log_obs: list[np.ndarray], moves: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """Posteriors of a chain over per-step candidate sets.

    Args:
        log_obs: per step t, (C_t,) log observation likelihoods.
        moves: per transition t, (C_t, C_{t+1}) ``P(candidate j at t+1 | candidate i at t)``.

    Returns:
        ``(gamma, xi, log_evidence)``: ``gamma[t]`` (C_t,) ``P(s_t | y)``, ``xi[t]``
        (C_t, C_{t+1}) ``P(s_t, s_{t+1} | y)``, and ``log p(y)`` (uniform initial cell
        over the first candidates; observation constants dropped).
    """
    L = len(log_obs)
    alpha: list[np.ndarray] = []
    log_c = 0.0
    e = np.exp(log_obs[0] - log_obs[0].max())
    a = e / e.sum()
    log_c += float(np.log(e.sum()) + log_obs[0].max() - np.log(e.size))
    alpha.append(a)
    for t in range(1, L):
        m = log_obs[t].max()
        a = (alpha[-1] @ moves[t - 1]) * np.exp(log_obs[t] - m)
        z = a.sum()
        if z <= 0:
            raise ParameterError(f"step {t}: no candidate cell of the pose is one move from the last ones; pose_noise_std too small?")
        alpha.append(a / z)
        log_c += float(np.log(z) + m)
    beta = [np.ones_like(alpha[-1])]
    for t in range(L - 2, -1, -1):
        m = log_obs[t + 1].max()
        b = moves[t] @ (np.exp(log_obs[t + 1] - m) * beta[0])
        beta.insert(0, b / b.sum())
    gamma = [x * y / np.sum(x * y) for x, y in zip(alpha, beta)]
    xi = []
    for t in range(L - 1):
        j = alpha[t][:, None] * moves[t] * (np.exp(log_obs[t + 1] - log_obs[t + 1].max()) * beta[t + 1])[None, :]
        xi.append(j / j.sum())
    return gamma, xi, log_c


def expected_transitions(
    episodes: list[NoisyEpisode],
    *,
    tile_map: TileMap,
    geometry: GridGeometry,
    probs: np.ndarray,
    pi: np.ndarray,
    pose_noise_std: float,
) -> Transitions:
    """The E-step: each episode's posterior pairs ``xi_t(s, s')`` under the dynamics
    ``probs`` (K, 5, 5) and policy ``pi`` (S, 5), as transitions weighted by ``xi``
    (weights below :data:`MIN_WEIGHT` and pairs no single move joins left out, each
    step's weights renormalised)."""
    if not np.isfinite(pose_noise_std) or pose_noise_std <= 0:
        raise ParameterError(f"pose_noise_std must be a finite number > 0 (m), got {pose_noise_std!r}")
    succ = successors(tile_map)
    P = state_outcome_probs(probs, tile_map.tile_of_state)  # (S, A, O)
    marginal = np.einsum("sa,sao->so", pi, P)
    rows: list[tuple[np.ndarray, ...]] = []
    for e, ep in enumerate(episodes):
        cand = [candidates(p, geometry, tile_map, pose_noise_std) for p in np.asarray(ep.points, dtype=np.float64)]
        moves, possible = [], []
        for t in range(len(cand) - 1):
            s, s2 = cand[t][0], cand[t + 1][0]
            a = int(ep.actions[t])
            out = marginal[s] if a == UNOBSERVED_ACTION else P[s, a]  # (C, O)
            hit = succ[s][:, :, None] == s2[None, None, :]  # (C, O, C')
            moves.append(np.einsum("co,coj->cj", out, hit) + MOVE_FLOOR)
            possible.append(hit.any(axis=1))
        # an observed action is evidence about the cell it was chosen in: pi(a_t | s_t)
        log_obs = [
            c[1] + (np.log(np.maximum(pi[c[0], int(ep.actions[t])], 1e-300)) if t < len(ep.actions) and ep.actions[t] >= 0 else 0.0)
            for t, c in enumerate(cand)
        ]
        _, xi, _ = forward_backward(log_obs, moves)
        for t, x in enumerate(xi):
            i, j = np.nonzero((x >= MIN_WEIGHT) & possible[t])
            if i.size == 0:
                continue  # only moves no single step makes explain this pair of poses: no transition
            rows.append(
                (cand[t][0][i], np.full(i.size, int(ep.actions[t])), cand[t + 1][0][j], np.full(i.size, e), x[i, j] / x[i, j].sum())
            )
    if not rows:
        z = np.zeros(0, dtype=np.int64)
        return Transitions(z, z, z, z, np.zeros(0))
    columns = [np.concatenate(c) for c in zip(*rows)]
    return Transitions(*columns)


def nearest_cells(episodes: list[NoisyEpisode], tile_map: TileMap, geometry: GridGeometry) -> list[np.ndarray]:
    """The nearest cell of every pose (the exact-pose reading), per episode."""
    out = []
    for ep in episodes:
        cells = [geometry.cell_of(float(x), float(y)) for x, y in ep.points]
        out.append(np.array([tile_map.state_of(*c) if c is not None else -1 for c in cells], dtype=np.int64))
    return out


def fit_with_pose_noise(
    estimator: Estimator,
    problem: IRLDProblem,
    episodes: list[NoisyEpisode],
    *,
    geometry: GridGeometry,
    pose_noise_std: float,
    iterations: int = 3,
) -> Estimate:
    """EM over the dynamics with the cells hidden: E-step :func:`expected_transitions` under
    the last estimate (first: the prior mean dynamics and its policy), M-step
    ``estimator.fit`` on the weighted transitions, warm-started; ``iterations`` rounds."""
    probs = problem.prior.mean
    pi = problem.solve(probs).pi
    estimate = None
    for _ in range(iterations):
        data = expected_transitions(
            episodes, tile_map=problem.tile_map, geometry=geometry, probs=probs, pi=pi, pose_noise_std=pose_noise_std
        )
        estimate = estimator.fit(problem, data, warm_start=estimate)
        probs, pi = estimate.probs, estimate.pi
    assert estimate is not None
    return estimate
