"""Noisy poses: an episode's cells as a hidden Markov chain, and EM over the dynamics.

Observation model: the person in cell s is seen at the pose ``y = centre(s) + e``,
``e ~ N(0, pose_noise_std^2 I)`` (metres).  The cells s_0..s_L of an episode are a
Markov chain with ``P(s_{t+1} | s_t) = T_theta(s_{t+1} | s_t, a_t)`` where the action
a_t is observed, and ``sum_a pi_theta(a | s_t) T_theta(s_{t+1} | s_t, a)`` where it is
not (:mod:`irld_ros.core.estimators.latent`); an observed action also weighs its cell by
``pi_theta(a_t | s_t)`` (the complete-data likelihood of eq. 2.10).  The candidate cells of a pose are those
within ``CANDIDATE_RADIUS`` standard deviations of it (at least the nearest cell), and a
move joins a candidate to at most 5 of the next pose's, so the compiled forward-backward
(:func:`.kernels.chain_posteriors`) costs O(5 L C) for C candidates per pose (the numpy
reference, dense move matrices, O(L C^2)).

:func:`e_step` is the E-step: the posterior ``xi_t(s, s')`` of each
consecutive pair of cells, as weighted transitions (s, a_t, s') that any estimator
taking :class:`~irld_ros.core.demos.Transitions` weights fits (the M-step).
:func:`fit_with_pose_noise` alternates the two to convergence from four starts, the
nearest-cell fit (which keeps the tile types a person avoids avoided in the first E-step),
the prior mean and two capable people (:func:`capable_probs`), and keeps the path of highest
evidence: EM converges to the optimum nearest its start, and at half a cell width of noise
the nearest cells' transitions are far enough from the truth that their optimum is not it.
Pairs that paths the evidence does not tell apart disagree on are not claimed
(:func:`em_ambiguity`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .config import EstimatorConfig
from .demos import UNOBSERVED_ACTION, Transitions, empty_transitions
from .dynamics import outcome_probs, state_outcome_probs
from .errors import ParameterError
from .estimators.uncertainty import AMBIGUITY_NATS, count_floor
from .geometry import GridGeometry
from .gridworld import TileMap, successors
from .planning import compiled_kernels

if TYPE_CHECKING:
    from .estimators.base import Estimate, Estimator, IRLDProblem  # noqa: F401

CANDIDATE_RADIUS = 4.0
"""Cells whose centre is within this many pose_noise_std of a pose are its candidates."""
MIN_WEIGHT = 1e-3
"""Posterior pair weights below this are left out of the expected transitions."""
MOVE_FLOOR = 1e-12
"""Added to every candidate pair's move probability, so that a pose beyond the candidate
radius of its true cell (or a move the current dynamics call impossible) cannot break the chain."""


MIN_POSE_STD = 1e-3
"""Smallest pose standard deviation used (m): a pose taken as exact still has its nearest cell as candidate."""


@dataclass
class NoisyEpisode:
    """One episode of observed poses: ``points`` (L + 1, 2) map-frame (x, y) in metres,
    ``actions`` (L,) the intended action of each step (-1: not observed), optionally
    ``stds`` (L + 1,) each pose's own standard deviation (m; NaN or 0: the model's
    ``pose_noise_std``), ``weights`` (L,) each step's data weight (default 1) and ``task``
    the episode's task (:mod:`irld_ros.core.tasks`; 0 on a plain map)."""

    points: np.ndarray
    actions: np.ndarray
    stds: np.ndarray | None = None
    weights: np.ndarray | None = None
    task: int = 0


def pose_std_of_covariance(var_x: float, var_y: float) -> float:
    """The isotropic standard deviation of a pose covariance's x and y variances,
    ``sqrt((var_x + var_y) / 2)`` (m); NaN where they are not finite and positive (a
    covariance left at zero, as many trackers send it, means "not known")."""
    if not (math.isfinite(var_x) and math.isfinite(var_y)) or var_x <= 0 or var_y <= 0:
        return math.nan
    return math.sqrt(0.5 * (var_x + var_y))


def episodes_of_transitions(transitions: Sequence[Any], *, geometry: GridGeometry, weights: np.ndarray | None = None) -> list[NoisyEpisode]:
    """The pose sequences of accepted transitions (anything with ``s``, ``s_next``, ``a``,
    ``episode``, ``pose`` and ``pose_next``, :class:`~irld_ros.core.pairing.ObservedPose`), in
    order: a run of transitions of one episode, each starting at the pose the one before ended
    at, is one :class:`NoisyEpisode` (a step the pairing left without a transition starts a new
    run).  A pose that was not kept (:data:`~irld_ros.core.pairing.NO_POSE`: accepted while no
    observation model read the poses) is its transition's cell, known: the cell's centre
    (``geometry``) at :data:`MIN_POSE_STD`.  ``weights`` (N,) are the transitions' data weights
    (default 1)."""
    W = geometry.width

    def located(pose: Any, state: int) -> tuple[float, float, float]:
        if math.isfinite(pose.x) and math.isfinite(pose.y):
            return float(pose.x), float(pose.y), float(pose.std)
        x, y = geometry.cell_center(*divmod(int(state), W))
        return x, y, MIN_POSE_STD

    starts = [located(tr.pose, tr.s) for tr in transitions]
    ends = [located(tr.pose_next, tr.s_next) for tr in transitions]
    runs: list[list[int]] = []
    for i, tr in enumerate(transitions):
        last = transitions[runs[-1][-1]] if runs else None
        joins = (
            last is not None
            and last.episode == tr.episode
            and getattr(last, "task", 0) == getattr(tr, "task", 0)
            and ends[runs[-1][-1]][:2] == starts[i][:2]
        )
        if joins:
            runs[-1].append(i)
        else:
            runs.append([i])
    w_all = np.ones(len(transitions)) if weights is None else np.asarray(weights, dtype=np.float64)
    episodes = []
    for idx in runs:
        poses = [starts[idx[0]]] + [ends[i] for i in idx]
        run_weights = w_all[idx]
        episodes.append(
            NoisyEpisode(
                np.array([p[:2] for p in poses], dtype=np.float64),
                np.array([transitions[i].a for i in idx], dtype=np.int64),
                np.array([p[2] for p in poses], dtype=np.float64),
                None if np.all(run_weights == 1.0) else run_weights,
                int(getattr(transitions[idx[0]], "task", 0)),
            )
        )
    return episodes


def candidates(point: np.ndarray, geometry: GridGeometry, tile_map: TileMap, std: float) -> tuple[np.ndarray, np.ndarray]:
    """The candidate states of one pose and ``log N(point; centre(s), std^2 I)`` of each (up to a constant)."""
    return candidate_sets(np.asarray(point, dtype=np.float64)[None], np.array([float(std)]), geometry, tile_map)[0]


def candidate_sets(points: np.ndarray, stds: np.ndarray, geometry: GridGeometry, tile_map: TileMap) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per pose (``points`` (n, 2), ``stds`` (n,) m) its candidate states, the cells whose centre
    is within :data:`CANDIDATE_RADIUS` stds (at least the nearest), and their log emissions
    ``-|y - centre(s)|^2 / (2 std^2)``; the poses of one window size at a time."""
    H, W = tile_map.shape
    res = geometry.resolution
    points, stds = np.asarray(points, dtype=np.float64).reshape(-1, 2), np.asarray(stds, dtype=np.float64).reshape(-1)
    reach = np.maximum(1, np.ceil(CANDIDATE_RADIUS * stds / res).astype(np.int64))
    out: list[tuple[np.ndarray, np.ndarray]] = [(np.zeros(0, dtype=np.int64), np.zeros(0))] * len(points)
    for R in np.unique(reach):
        idx = np.flatnonzero(reach == R)
        y, sd = points[idx], stds[idx, None]
        r0 = H - 1 - np.floor((y[:, 1] - geometry.origin_y) / res).astype(np.int64)
        c0 = np.floor((y[:, 0] - geometry.origin_x) / res).astype(np.int64)
        dr, dc = (x.reshape(-1) for x in np.meshgrid(np.arange(-R, R + 1), np.arange(-R, R + 1), indexing="ij"))
        rr, cc = r0[:, None] + dr[None, :], c0[:, None] + dc[None, :]
        inside = np.ones(rr.shape, dtype=bool) if tile_map.wrap else (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        d2 = (geometry.origin_x + (cc + 0.5) * res - y[:, :1]) ** 2 + (geometry.origin_y + (H - 1 - rr + 0.5) * res - y[:, 1:]) ** 2
        nearest = np.min(np.where(inside, d2, np.inf), axis=1, keepdims=True)
        keep = inside & (d2 <= np.maximum((CANDIDATE_RADIUS * sd) ** 2, np.where(np.isfinite(nearest), nearest, 0.0)))
        states, log_obs = (rr % H) * W + cc % W, -0.5 * d2 / sd**2
        narrow = tile_map.wrap and 2 * R + 1 > min(H, W)  # the window wraps onto itself: one entry per cell
        for row, k in enumerate(idx):
            st, lo = states[row][keep[row]], log_obs[row][keep[row]]
            if narrow:
                order = np.argsort(-lo)
                st, first = np.unique(st[order], return_index=True)
                lo = lo[order][first]
            out[k] = (st.astype(np.int64), lo)
    return out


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


@dataclass
class PoseChain:
    """What the E-step of one episode needs that does not depend on theta: per pose t the
    candidate states ``states[t]`` and their ``log_obs[t]``, per transition t the outcome
    successors ``nexts[t]`` (C_t, 5) (outcome o of candidate i reaches candidate
    ``nexts[t][i, o]`` of pose t + 1; -1 none), the actions and the steps' weights; per pose its std (m), whether that is the model's
    ``pose_noise_std`` (not the pose's own) and the Gaussian's log normaliser
    ``-log(2 pi std^2)`` (with the resolution's cell area, so evidences at different
    noise levels compare)."""

    states: list[np.ndarray]
    log_obs: list[np.ndarray]
    nexts: list[np.ndarray]
    actions: np.ndarray
    weights: np.ndarray
    task: int = 0
    stds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    model_noise: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    log_norm: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def hits(self) -> list[np.ndarray]:
        """Per transition t the outcome hits (C_t, 5, C_{t+1}): outcome o of candidate i reaches candidate j."""
        return [n[:, :, None] == np.arange(len(s))[None, None, :] for n, s in zip(self.nexts, self.states[1:])]


def next_candidates(states: np.ndarray, following: np.ndarray, succ: np.ndarray) -> np.ndarray:
    """(C, 5): the index in ``following`` (the next pose's candidate states, distinct) of each
    outcome's successor of ``states``; -1 where it is none of them."""
    order = np.argsort(following, kind="stable")
    ranked = following[order]
    target = succ[states]
    at = np.minimum(np.searchsorted(ranked, target), ranked.size - 1)
    return np.where(ranked[at] == target, order[at], -1)


def pose_stds(episode: NoisyEpisode, pose_noise_std: float) -> np.ndarray:
    """Each pose's standard deviation: its own where the episode has one (> 0), else
    ``pose_noise_std``; at least :data:`MIN_POSE_STD`."""
    n = len(episode.points)
    own = np.full(n, np.nan) if episode.stds is None else np.asarray(episode.stds, dtype=np.float64)
    std = np.where(np.isfinite(own) & (own > 0), own, pose_noise_std)
    return np.maximum(std, MIN_POSE_STD)


def pose_chains(episodes: list[NoisyEpisode], *, tile_map: TileMap, geometry: GridGeometry, pose_noise_std: float) -> list[PoseChain]:
    """The :class:`PoseChain` of each episode (computed once for every EM round); a pose's
    standard deviation is :func:`pose_stds`'s, so ``pose_noise_std`` must be > 0 unless every
    pose has its own."""
    number = not isinstance(pose_noise_std, bool) and isinstance(pose_noise_std, (int, float)) and math.isfinite(pose_noise_std)
    own = bool(episodes) and all(ep.stds is not None and bool(np.all(np.isfinite(ep.stds) & (np.asarray(ep.stds) > 0))) for ep in episodes)
    if not number or pose_noise_std < 0 or (pose_noise_std == 0 and not own):
        raise ParameterError(f"pose_noise_std must be a finite number > 0 (m), got {pose_noise_std!r}")
    hidden = [i for i, ep in enumerate(episodes) if ep.task < 0]
    if hidden:
        raise ParameterError(
            f"episode {hidden[0]} has a hidden goal (task {episodes[hidden[0]].task}): the observation model needs each episode's goal"
        )
    succ = successors(tile_map)
    chains = []
    for ep in episodes:
        stds = pose_stds(ep, pose_noise_std)
        cand = candidate_sets(np.asarray(ep.points, dtype=np.float64), stds, geometry, tile_map)
        nexts = [next_candidates(s, s2, succ) for (s, _), (s2, _) in zip(cand, cand[1:])]
        weights = np.ones(len(ep.actions)) if ep.weights is None else np.asarray(ep.weights, dtype=np.float64)
        given = np.full(len(stds), np.nan) if ep.stds is None else np.asarray(ep.stds, dtype=np.float64)
        model = ~(np.isfinite(given) & (given > 0))
        log_norm = -np.log(2.0 * np.pi * stds**2 / geometry.resolution**2)
        chains.append(
            PoseChain(
                [c[0] for c in cand],
                [c[1] for c in cand],
                nexts,
                np.asarray(ep.actions, dtype=np.int64),
                weights,
                ep.task,
                stds,
                model,
                log_norm,
            )
        )
    return chains


class EStep(NamedTuple):
    """What one E-step gives: the expected transitions, ``log p(y, a | theta)`` of every
    episode summed (:func:`forward_backward`'s evidence, observation constants included),
    and the posterior sum of squared pose-to-centre distances over the poses that use the
    model's noise (m^2) with their number (the noise M-step, :func:`noise_update`)."""

    transitions: Transitions
    log_evidence: float
    squared_distance: float
    model_poses: int
    certainty: np.ndarray = field(default_factory=lambda: np.zeros(0))


def e_step(chains: list[PoseChain], *, tile_map: TileMap, probs: np.ndarray, pi: np.ndarray, kernels: str | None = None) -> EStep:
    """The E-step: each episode's posterior pairs ``xi_t(s, s')`` under the dynamics
    ``probs`` (K, 5, 5) and policy ``pi`` (S, 5) (a task union's: the episode's task's
    rows, :mod:`irld_ros.core.tasks`), as transitions weighted by ``xi`` (weights below
    :data:`MIN_WEIGHT` and pairs no single move joins left out, each step's weights
    renormalised to the step's own weight), of the episode's task; with the evidence and
    the noise statistics of :class:`EStep`; ``certainty`` (N,) is each transition's
    posterior share of its step (1 where the step's cells are certain).

    ``kernels`` (:data:`~.planning.KERNELS`): numba runs the forward-backward of all
    episodes in :func:`.kernels.chain_posteriors` (O(5 C) a step, the move matrices never
    formed), numpy the reference :func:`e_step_reference`; they agree to rounding."""
    jit = compiled_kernels(kernels)
    if jit is None or not chains:
        return e_step_reference(chains, tile_map=tile_map, probs=probs, pi=pi)
    pack = ChainPack.of(chains, int(np.asarray(tile_map.tiles).size))
    gamma, xi, log_c, bad = jit.chain_posteriors(
        pack.log_obs,
        pack.pose_ptr,
        pack.episode_ptr,
        pack.state,
        pack.nexts,
        pack.action,
        pack.offset,
        np.ascontiguousarray(tile_map.tile_of_state, dtype=np.int64),
        np.ascontiguousarray(probs, dtype=np.float64),
        np.ascontiguousarray(pi, dtype=np.float64),
        MOVE_FLOOR,
    )
    if bad >= 0:
        t = int(bad - pack.episode_ptr[np.searchsorted(pack.episode_ptr, bad, side="right") - 1])
        raise ParameterError(f"step {t}: no candidate cell of the pose is one move from the last ones; pose_noise_std too small?")
    evidence = float(np.sum(log_c)) + pack.log_norm
    model = pack.model_noise[pack.pose]
    squared = float(np.sum(gamma[model] * (-2.0 * pack.std[pack.pose[model]] ** 2 * pack.log_obs[model])))
    poses = int(np.count_nonzero(pack.model_noise))
    i, o = np.nonzero((xi >= MIN_WEIGHT) & (pack.nexts >= 0))
    if i.size == 0:
        return EStep(empty_transitions(), evidence, squared, poses)
    p, j = pack.pose[i], pack.nexts[i, o]
    order = np.lexsort((j, i))  # as the reference: by candidate pair (i, j) of each step
    i, p, j, x = i[order], p[order], j[order], xi[i, o][order]
    share = x / np.bincount(p, weights=x, minlength=pack.pose_ptr.size - 1)[p]
    s_next = pack.state[pack.pose_ptr[p + 1] + j]
    episode = pack.pose_episode[p]
    tasks = pack.task[episode]
    data = Transitions(pack.state[i], pack.action[p], s_next, episode, pack.weight[p] * share, tasks)
    return EStep(data, evidence, squared, poses, share)


class ChainPack(NamedTuple):
    """:class:`PoseChain` s flat, as :func:`.kernels.chain_posteriors` takes them: per
    candidate its ``state``, ``log_obs`` and ``nexts`` (-1 rows on an episode's last pose) and
    ``pose``; per pose ``pose_ptr`` (its candidates), ``action`` (-2 on the last pose),
    ``weight`` (its step's; 0 on the last), ``std``, ``model_noise`` and ``pose_episode``; per
    episode ``episode_ptr`` (its poses), ``task`` and ``offset`` (the task's first state);
    ``log_norm`` the Gaussians' log normalisers summed."""

    state: np.ndarray
    log_obs: np.ndarray
    nexts: np.ndarray
    pose: np.ndarray
    pose_ptr: np.ndarray
    action: np.ndarray
    weight: np.ndarray
    std: np.ndarray
    model_noise: np.ndarray
    pose_episode: np.ndarray
    episode_ptr: np.ndarray
    task: np.ndarray
    offset: np.ndarray
    log_norm: float

    @staticmethod
    def of(chains: list[PoseChain], cells: int) -> ChainPack:
        """The pack of ``chains`` on a map of ``cells`` cells per task."""
        sizes = np.array([len(s) for c in chains for s in c.states], dtype=np.int64)
        n_poses = np.array([len(c.states) for c in chains], dtype=np.int64)
        last = [np.full((len(c.states[-1]), 5), -1, dtype=np.int64) for c in chains]
        task = np.array([c.task for c in chains], dtype=np.int64)
        return ChainPack(
            np.concatenate([s for c in chains for s in c.states]).astype(np.int64),
            np.concatenate([lo for c in chains for lo in c.log_obs]).astype(np.float64),
            np.concatenate([n for c, end in zip(chains, last) for n in (*c.nexts, end)]).astype(np.int64),
            np.repeat(np.arange(sizes.size), sizes),
            np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            np.concatenate([np.append(c.actions, -2) for c in chains]).astype(np.int64),
            np.concatenate([np.append(c.weights, 0.0) for c in chains]).astype(np.float64),
            np.concatenate([c.stds for c in chains]).astype(np.float64),
            np.concatenate([c.model_noise for c in chains]).astype(bool),
            np.repeat(np.arange(len(chains)), n_poses),
            np.concatenate([[0], np.cumsum(n_poses)]).astype(np.int64),
            task,
            task * cells,
            float(sum(float(np.sum(c.log_norm)) for c in chains)),
        )


def e_step_reference(chains: list[PoseChain], *, tile_map: TileMap, probs: np.ndarray, pi: np.ndarray) -> EStep:
    """:func:`e_step` in numpy, one episode at a time (:func:`forward_backward` on the dense move matrices)."""
    P = state_outcome_probs(probs, tile_map.tile_of_state)  # (S, A, O), union states for a task union
    marginal = np.einsum("sa,sao->so", pi, P)
    log_pi = np.log(np.maximum(pi, 1e-300))
    cells = int(np.asarray(tile_map.tiles).size)
    rows: list[tuple[np.ndarray, ...]] = []
    evidence, squared, poses = 0.0, 0.0, 0
    for e, chain in enumerate(chains):
        off = chain.task * cells  # the episode's task's copy of the states
        moves, hits = [], chain.hits
        for t, hit in enumerate(hits):
            s, a = chain.states[t] + off, int(chain.actions[t])
            out = marginal[s] if a == UNOBSERVED_ACTION else P[s, a]  # (C, O)
            moves.append(np.einsum("co,coj->cj", out, hit) + MOVE_FLOOR)
        # an observed action is evidence about the cell it was chosen in: pi(a_t | s_t)
        log_obs = [
            lo + (log_pi[s + off, int(chain.actions[t])] if t < len(chain.actions) and chain.actions[t] >= 0 else 0.0)
            for t, (s, lo) in enumerate(zip(chain.states, chain.log_obs))
        ]
        gamma, xi, log_c = forward_backward(log_obs, moves)
        evidence += log_c + float(np.sum(chain.log_norm))
        for g, lo, sd, model in zip(gamma, chain.log_obs, chain.stds, chain.model_noise):
            if model:
                squared += float(np.sum(g * (-2.0 * sd**2 * lo)))
                poses += 1
        for t, x in enumerate(xi):
            i, j = np.nonzero((x >= MIN_WEIGHT) & hits[t].any(axis=1))
            if i.size == 0:
                continue  # only moves no single step makes explain this pair of poses: no transition
            actions = np.full(i.size, int(chain.actions[t]))
            share = x[i, j] / x[i, j].sum()
            weight = chain.weights[t] * share
            rows.append(
                (chain.states[t][i], actions, chain.states[t + 1][j], np.full(i.size, e), weight, np.full(i.size, chain.task), share)
            )
    if not rows:
        return EStep(empty_transitions(), evidence, squared, poses)
    cols = [np.concatenate(c) for c in zip(*rows)]
    return EStep(Transitions(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5]), evidence, squared, poses, cols[6])


def step_counts(step: EStep, tile_map: TileMap) -> tuple[np.ndarray, np.ndarray]:
    """(K, A) ``(sum w, sum w c)`` over each (tile type, action)'s expected transitions:
    their weight, and their effective number (``w`` a transition's weight, ``c`` its share
    of its step, :class:`EStep`).  A transition of unobserved action counts for every action
    of its tile type."""
    K = tile_map.n_tile_types
    full, effective = np.zeros((K, 5)), np.zeros((K, 5))
    data = step.transitions
    k = tile_map.tile_of_state[data.s]
    w, c = data.weight, step.certainty
    seen = data.a >= 0
    np.add.at(full, (k[seen], data.a[seen]), w[seen])
    np.add.at(effective, (k[seen], data.a[seen]), (w * c)[seen])
    np.add.at(full, k[~seen], w[~seen, None] * np.ones(5))
    np.add.at(effective, k[~seen], (w * c)[~seen, None] * np.ones(5))
    return full, effective


def missing_information(step: EStep, tile_map: TileMap) -> np.ndarray:
    """(K, A) factor >= 1 by which the cells' uncertainty widens the variance of each
    (tile type, action)'s probabilities: ``sum w / sum w c`` over its expected transitions
    (:func:`step_counts`).

    The M-step fits the expected transitions as if they were observed, and its Laplace
    information is the complete-data one; the information the poses carry is less by the
    missing information (Louis 1982).  A step whose cells are certain counts fully
    (``c = 1``); one split over n equally likely pairs of cells counts as ``1 / n`` of a
    transition (the effective size ``1 / sum c^2`` of its split).  That is an approximation
    of the observed information, exact where the candidate pairs are indistinguishable."""
    full, effective = step_counts(step, tile_map)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(effective > 0, full / np.maximum(effective, 1e-300), 1.0)
    return np.asarray(np.maximum(factor, 1.0))


def noise_update(step: EStep, current: float) -> float:
    """The M-step of the pose noise (m): ``sqrt(sum_t E[|y_t - centre(s_t)|^2] / (2 n))``
    over the ``n`` poses that use the model's noise (the maximum-likelihood isotropic
    variance of a 2-D Gaussian under the posterior of the cells), at least
    :data:`MIN_POSE_STD`; ``current`` where no pose uses it."""
    if step.model_poses == 0:
        return current
    return max(math.sqrt(step.squared_distance / (2.0 * step.model_poses)), MIN_POSE_STD)


def noise_evident(episodes: list[NoisyEpisode], tile_map: TileMap, geometry: GridGeometry) -> bool:
    """Whether the poses show noise: two consecutive poses whose nearest cells no single move
    joins (a jump no person makes), on the map.  Noise well below a cell's width almost never
    puts a pose in another cell, and then reading each pose as its nearest cell is exact."""
    return jumps(episodes, tile_map, geometry) > 0


def jumps(episodes: list[NoisyEpisode], tile_map: TileMap, geometry: GridGeometry) -> int:
    """How many consecutive pose pairs on the map have nearest cells no single move joins."""
    succ = successors(tile_map)
    count = 0
    for ep in episodes:
        s = nearest_states(ep, tile_map, geometry)
        count += sum(1 for t in range(len(s) - 1) if s[t] >= 0 and s[t + 1] >= 0 and s[t + 1] not in succ[s[t]])
    return count


def nearest_states(episode: NoisyEpisode, tile_map: TileMap, geometry: GridGeometry) -> np.ndarray:
    """Each pose's nearest cell's state (on a wrapping map a pose off the grid wraps into it);
    -1 for a pose off a map that does not wrap."""
    H, W = tile_map.shape
    points = np.asarray(episode.points, dtype=np.float64)
    u = np.floor((points[:, 0] - geometry.origin_x) / geometry.resolution).astype(np.int64)
    v = np.floor((points[:, 1] - geometry.origin_y) / geometry.resolution).astype(np.int64)
    r, c = H - 1 - v, u
    if tile_map.wrap:
        r, c = r % H, c % W
    inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
    return np.asarray(np.where(inside, r * W + c, -1))


def nearest_transitions(episodes: list[NoisyEpisode], tile_map: TileMap, geometry: GridGeometry) -> Transitions:
    """Each pose's nearest cell (the exact-pose reading; on a wrapping map a pose off the grid
    wraps into it), the consecutive pairs one move joins as transitions."""
    succ = successors(tile_map)
    rows = []
    for e, ep in enumerate(episodes):
        s = nearest_states(ep, tile_map, geometry)
        for t in range(len(s) - 1):
            if s[t] >= 0 and s[t + 1] >= 0 and s[t + 1] in succ[s[t]]:
                rows.append((s[t], int(ep.actions[t]), s[t + 1], e, 1.0 if ep.weights is None else float(ep.weights[t]), ep.task))
    if not rows:
        return empty_transitions()
    s0, a, s1, episode, weight, task = (np.array(col) for col in zip(*rows))
    return Transitions(s0, a, s1, episode, weight.astype(np.float64), task)


EM_PARTIAL_MAX_ITER = 30
"""Optimiser iterations of an M-step before the last one (generalised EM: such an M-step
need only raise the objective, Neal & Hinton 1998); the last M-step runs to convergence."""
EM_TOL_NATS = 0.1
"""EM stops when a round raises the evidence ``log p(y, a | theta, noise)`` by less than this."""
CAPABLE_START_SHARES = (0.6, 0.9)
"""The capable-person starts of a cold EM fit: each action has its intended outcome with one
of these probabilities and the other four share the rest (:func:`capable_probs`)."""
INITIAL_NOISE_CELLS = 0.3
"""Where the pose noise is estimated and no value is given: the first E-step's noise, in cell widths."""


def fit_with_pose_noise(
    estimator: Estimator,
    problem: IRLDProblem,
    episodes: list[NoisyEpisode],
    *,
    geometry: GridGeometry,
    pose_noise_std: float,
    iterations: int = 2,
    warm_start: Estimate | None = None,
    estimate_noise: bool = False,
) -> Estimate:
    """EM over the dynamics with the cells hidden: rounds of the E-step :func:`e_step`
    under the last estimate and the M-step ``estimator.fit`` on the weighted transitions,
    warm-started, until a round raises the evidence by less than :data:`EM_TOL_NATS` or
    after ``iterations`` rounds.  The first estimate is ``warm_start`` (the node's last
    one) or else each of four starts, the path of highest evidence kept: the nearest-cell
    fit (:func:`nearest_transitions`), the prior mean and :func:`capable_probs` at each of
    :data:`CAPABLE_START_SHARES`; :func:`em_ambiguity` withholds what the others within
    :data:`~.estimators.uncertainty.AMBIGUITY_NATS` put elsewhere.  Its flags take
    :func:`noisy_pose_limit`.  Every fit
    but the last is partial (at most :data:`EM_PARTIAL_MAX_ITER` iterations, no uncertainty
    step): the last estimate is returned, with its uncertainty, and
    ``extra["pose_noise_std"]``, ``extra["em_rounds"]`` and ``extra["em_evidence"]`` say
    how it ended.

    ``estimate_noise``: the noise of the poses without their own std is a parameter too,
    updated after each E-step by :func:`noise_update` (EM over the emission variance),
    from ``pose_noise_std`` or, where that is 0, :data:`INITIAL_NOISE_CELLS` cell widths;
    the warm start's estimate where it has one.

    The discount is held at the configured gamma here (``estimate_gamma`` off): with it free,
    the rounds on noisy poses let nearly random fits (beta 0.7-0.9) run to gamma 0.97-0.98, where
    a never-entered tile type reads as strongly avoided and is claimed stuck at std 0.001-0.02
    (the calibration's validation seed 3004 and test seed 5012 at 0.2-0.4 cell widths; see
    docs/model.md)."""
    problem = problem.with_transitions_inferred()
    config = problem.config
    partial = type(problem).create(
        problem.tile_map, config.with_updates(max_iter=min(config.max_iter, EM_PARTIAL_MAX_ITER), uncertainty="none")
    )
    noise = float(pose_noise_std)
    if estimate_noise:
        carried = (warm_start.extra.get("pose_noise_std") if warm_start is not None else None) or 0.0
        noise = float(carried) if carried > 0 else (noise if noise > 0 else INITIAL_NOISE_CELLS * geometry.resolution)
    path = EMPath(estimator, partial, episodes, geometry, estimate_noise)
    chains = pose_chains(episodes, tile_map=problem.tile_map, geometry=geometry, pose_noise_std=noise)  # both starts' first E-steps
    if warm_start is not None:
        runs = [path.run(warm_start.probs, warm_start.pi, warm_start, noise, chains, iterations)]
    else:
        quick = type(problem).create(problem.tile_map, config.with_updates(uncertainty="none"))
        nearest = estimator.fit(quick, nearest_transitions(episodes, problem.tile_map, geometry))
        hypotheses = [problem.prior.mean] + [capable_probs(problem.tile_map.n_tile_types, q) for q in CAPABLE_START_SHARES]
        runs = [path.run(nearest.probs, nearest.pi, nearest, noise, chains, iterations)]
        runs += [path.run(probs, problem.solve(probs).pi, None, noise, chains, iterations) for probs in hypotheses]
    best = max(runs, key=lambda run: run.step.log_evidence)
    estimate = estimator.fit(problem, best.step.transitions, warm_start=explore_again(best.estimate))
    step, noise, rounds, last = best.step, best.noise, best.rounds, best.step.log_evidence
    counts = step_counts(step, problem.tile_map)[1]  # no claim tighter than the effective transitions (uncertainty.count_floor)
    floor = count_floor(estimate.probs, estimate.prob_std, counts, problem.config.identifiable_outcomes)
    ambiguous = em_ambiguity(problem, estimate.probs, best, runs)
    limit = noisy_pose_limit(config, step)
    estimate = estimate.widened(
        problem, np.maximum(missing_information(step, problem.tile_map), floor), withheld=ambiguous, std_limit=limit
    )
    if estimator.name == "ed":
        withheld = evidence_boundary(problem, estimate, best.chains, counts)
        estimate = estimate.widened(problem, withheld=withheld, std_limit=limit)
        estimate.extra["evidence_withheld"] = withheld.tolist()
    estimate.extra["em_ambiguous"] = ambiguous.tolist()
    estimate.extra.update(pose_noise_std=noise, em_rounds=rounds, em_evidence=last, em_start_evidence=[r.step.log_evidence for r in runs])
    return estimate


def noisy_pose_limit(config: EstimatorConfig, step: EStep) -> float:
    """``identifiable_std`` of an EM estimate: the smaller of ``identifiable_std`` and
    ``pose_noise_identifiable_std`` where the cells of the last E-step are uncertain (a
    transition's certainty below 1), ``identifiable_std`` where every one is certain (poses
    known to be their cells: the plain fit's claims)."""
    certain = bool(np.all(np.asarray(step.certainty) >= 1.0))
    return config.identifiable_std if certain else min(config.identifiable_std, config.pose_noise_identifiable_std)


def em_ambiguity(problem: IRLDProblem, probs: np.ndarray, best: EMRun, runs: list[EMRun]) -> np.ndarray:
    """(K, A) bool: the pairs that another EM path, ending within
    :data:`~.estimators.uncertainty.AMBIGUITY_NATS` of the evidence of the ``best`` one,
    puts elsewhere than ``probs`` (:func:`~.estimators.uncertainty.ambiguous_pairs`): optima
    of the evidence that the poses do not tell apart, ruled on as ED rules on its other
    starts' optima of J (``ed.ambiguity``)."""
    from .estimators.ed import ambiguity

    alternatives = [
        np.asarray(run.estimate.probs)
        for run in runs
        if run is not best and run.estimate is not None and run.step.log_evidence >= best.step.log_evidence - AMBIGUITY_NATS
    ]
    found = ambiguity(problem, np.asarray(probs), alternatives, None) if alternatives else None
    return np.zeros(np.shape(probs)[:2], dtype=bool) if found is None else found


def capable_probs(n_tile_types: int, share: float) -> np.ndarray:
    """(K, 5, 5): every tile type's action ``a`` has outcome ``a`` with probability
    ``share``, the others ``(1 - share) / 4`` each."""
    probs = np.full((n_tile_types, 5, 5), (1.0 - share) / 4.0)
    probs[:, np.arange(5), np.arange(5)] = share
    return probs


def evidence_boundary(problem: IRLDProblem, estimate: Estimate, chains: list[PoseChain], counts: np.ndarray) -> np.ndarray:
    """(K, A) bool: ED's likelihood-ratio check at 0 and 1 (``ed.boundary_ambiguity``) on
    the marginal evidence of the poses, ``log p(poses | p, pi)`` of :func:`e_step` with the
    policy solved at each trial dynamics and the fit's beta, instead of J on the last
    E-step's weighted transitions.  Those weights were inferred under the estimate itself,
    so J on them favours it: a tile type the person never stood on, estimated stuck, keeps
    the E-step's weight of "was there and stayed" however far a trial moves it.  ``counts``:
    the effective transitions of each pair (:func:`step_counts`)."""
    from .estimators.ed import boundary_ambiguity

    fitted = type(problem).create(problem.tile_map, estimate.fitted_config(problem.config))
    kernels = problem.config.kernels

    def evidence(theta: np.ndarray) -> float:
        probs = outcome_probs(theta)
        return e_step(chains, tile_map=problem.tile_map, probs=probs, pi=fitted.solve(probs).pi, kernels=kernels).log_evidence

    flags = np.asarray(estimate.action_identifiable, dtype=bool)
    return boundary_ambiguity(problem, evidence, np.asarray(estimate.theta), flags, counts)


def explore_again(estimate: Estimate | None) -> Estimate | None:
    """``estimate`` as a warm start whose fit runs ED's other starts (the unobserved and
    latent tile types' hypotheses, ``ed.alternative_starts``) and its ambiguity check as a
    cold fit does: the last M-step's data are the E-step's, whose observed tile types can
    differ from those of the fit that explored last (the nearest cells)."""
    if estimate is None:
        return None
    return replace(estimate, extra={**estimate.extra, "explored_at_transitions": 0.0})


class EMRun(NamedTuple):
    """Where one EM path ended: the last E-step, the estimate it was taken under (None:
    the path's start had none), the noise, the rounds and the pose chains at that noise."""

    step: EStep
    estimate: Estimate | None
    noise: float
    rounds: int
    chains: list[PoseChain]


@dataclass
class EMPath:
    """EM rounds of :func:`fit_with_pose_noise` from one start, with partial M-steps."""

    estimator: Estimator
    partial: IRLDProblem
    episodes: list[NoisyEpisode]
    geometry: GridGeometry
    estimate_noise: bool

    def run(
        self, probs: np.ndarray, pi: np.ndarray, estimate: Estimate | None, noise: float, chains: list[PoseChain], iterations: int
    ) -> EMRun:
        """E-steps from the dynamics ``probs`` and policy ``pi`` (``estimate`` warm-starts the
        first M-step where given) over ``chains`` (:func:`pose_chains` at ``noise``), each
        followed by a partial M-step, until a round raises the evidence by less than
        :data:`EM_TOL_NATS` or ``iterations`` E-steps ran; the last E-step is returned before
        its M-step."""
        tile_map = self.partial.tile_map
        last = -math.inf
        for rounds in range(1, iterations + 1):
            step = e_step(chains, tile_map=tile_map, probs=probs, pi=pi, kernels=self.partial.config.kernels)
            done = rounds == iterations or step.log_evidence - last < EM_TOL_NATS
            last = step.log_evidence
            if self.estimate_noise and not done:
                updated = noise_update(step, noise)
                if abs(updated - noise) > 1e-3 * self.geometry.resolution:
                    noise = updated
                    chains = pose_chains(self.episodes, tile_map=tile_map, geometry=self.geometry, pose_noise_std=noise)
            if done:
                return EMRun(step, estimate, noise, rounds, chains)
            estimate = self.estimator.fit(self.partial, step.transitions, warm_start=estimate)
            probs, pi = estimate.probs, estimate.pi
        raise ParameterError("EM needs at least one round")
