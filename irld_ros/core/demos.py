"""Demonstrations: the Boltzmann-rational simulated human and transition arrays.

A :class:`Transitions` holds observed (s, a, s') triples with the episode each belongs
to, an optional weight per transition (the node's forgetting factor) and the task of
its episode (an index into the map's reward maps, :mod:`irld_ros.core.tasks`).  The
simulated person acts with pi(a|s) = softmax(beta Q*(s, a)) where Q* is the soft-optimal
Q under the *true* dynamics (thesis eq. 2.1-2.4), and the world answers with the true
outcome probabilities.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .dynamics import state_outcome_probs
from .errors import DemonstrationError, ParameterError
from .gridworld import N_ACTIONS, STAY, TileMap, successors
from .planning import soft_value_iteration, soft_value_iteration_tasks
from .tasks import in_union, successor_table

UNOBSERVED_ACTION = -1
"""The action of a transition whose intended action was not observed (a pose-only
tracker): the likelihood marginalises it (:mod:`irld_ros.core.estimators.latent`)."""


@dataclass(frozen=True)
class Transitions:
    """Observed transitions, one row each.

    Attributes:
        s: (N,) state indices; a: (N,) action indices (0..4, or :data:`UNOBSERVED_ACTION`);
        s_next: (N,) next states.
        episode: (N,) episode id of each transition (non-decreasing not required).
        weight: (N,) non-negative weight per transition (1 = fully counted).
        task: (N,) task of each transition's episode, an index into the reward maps of a
            :class:`~irld_ros.core.tasks.TaskUnionMap` (0 = the map's own reward).
    """

    s: np.ndarray
    a: np.ndarray
    s_next: np.ndarray
    episode: np.ndarray
    weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    task: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        n = len(self.s)
        for name in ("s", "a", "s_next", "episode"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.int64).reshape(-1))
            if len(getattr(self, name)) != n:
                raise DemonstrationError(f"transition arrays differ in length: s has {n}, {name} has {len(getattr(self, name))}")
        w = np.asarray(self.weight, dtype=np.float64).reshape(-1)
        if w.size == 0:
            w = np.ones(n)
        if w.size != n:
            raise DemonstrationError(f"weight has {w.size} entries for {n} transitions")
        object.__setattr__(self, "weight", w)
        task = np.asarray(self.task, dtype=np.int64).reshape(-1)
        if task.size == 0:
            task = np.zeros(n, dtype=np.int64)
        if task.size != n:
            raise DemonstrationError(f"task has {task.size} entries for {n} transitions")
        object.__setattr__(self, "task", task)

    def __len__(self) -> int:
        return int(self.s.size)

    @property
    def n_episodes(self) -> int:
        """Number of distinct episodes."""
        return int(np.unique(self.episode).size)

    def without_actions(self) -> Transitions:
        """These transitions with every action :data:`UNOBSERVED_ACTION` (the cells as a
        pose-only track gives them)."""
        return replace(self, a=np.full(self.a.shape, UNOBSERVED_ACTION, dtype=np.int64))

    @staticmethod
    def concatenate(parts: list[Transitions]) -> Transitions:
        """All transitions of ``parts`` in order."""
        if not parts:
            return empty_transitions()
        return Transitions(
            s=np.concatenate([p.s for p in parts]),
            a=np.concatenate([p.a for p in parts]),
            s_next=np.concatenate([p.s_next for p in parts]),
            episode=np.concatenate([p.episode for p in parts]),
            weight=np.concatenate([p.weight for p in parts]),
            task=np.concatenate([p.task for p in parts]),
        )


def empty_transitions() -> Transitions:
    """A Transitions with no rows."""
    z = np.zeros(0, dtype=np.int64)
    return Transitions(z, z, z, z, np.zeros(0))


def in_map_states(tile_map: TileMap, data: Transitions) -> Transitions:
    """The transitions in the map's state indices: for a
    :class:`~irld_ros.core.tasks.TaskUnionMap` each (s, s') of task t as ``(t S + s, t S + s')``;
    a plain map's transitions unchanged (every task must be 0).

    Raises:
        DemonstrationError: naming the first transition whose task the map does not have.
    """
    s = in_union(tile_map, data.s, data.task)
    if s is data.s:
        return data
    return Transitions(s, data.a, in_union(tile_map, data.s_next, data.task), data.episode, data.weight, data.task)


def check_transitions(tile_map: TileMap, data: Transitions, *, allow_unobserved: bool = False) -> np.ndarray:
    """Validate demonstrations against a map; return the outcome mask of each row.

    An unobserved action (:data:`UNOBSERVED_ACTION`) is accepted only with
    ``allow_unobserved`` (the likelihoods that marginalise it).

    Returns:
        ``mask[i, o]`` = True where relative outcome o leads from s_i to s'_i; (N, 5).

    Raises:
        DemonstrationError: naming the first bad row (state out of range, unknown
            action, negative or non-finite weight, or a transition that no outcome
            of the five relative moves explains).
    """
    S = tile_map.n_states
    for name in ("s", "s_next"):
        values = getattr(data, name)
        bad = np.flatnonzero((values < 0) | (values >= S))
        if bad.size:
            i = int(bad[0])
            raise DemonstrationError(f"transition {i}: state {name}={int(values[i])} is out of range; the map has {S} states (0..{S - 1})")
    bad = np.flatnonzero(((data.a < 0) & (data.a != UNOBSERVED_ACTION)) | (data.a >= N_ACTIONS))
    if bad.size:
        i = int(bad[0])
        raise DemonstrationError(
            f"transition {i}: action {int(data.a[i])} is not one of 0..{N_ACTIONS - 1} (up, right, down, left, stay)"
            f" or {UNOBSERVED_ACTION} (not observed)"
        )
    bad = np.flatnonzero(data.a == UNOBSERVED_ACTION) if not allow_unobserved else np.zeros(0, dtype=np.int64)
    if bad.size:
        i = int(bad[0])
        raise DemonstrationError(
            f"transition {i}: the action is not observed ({UNOBSERVED_ACTION}); only the ed method marginalises unobserved actions"
        )
    bad = np.flatnonzero(~np.isfinite(data.weight) | (data.weight < 0))
    if bad.size:
        i = int(bad[0])
        raise DemonstrationError(f"transition {i}: weight (count) {float(data.weight[i])!r} must be finite and >= 0")
    succ = successor_table(tile_map)
    mask = succ[data.s] == data.s_next[:, None]
    bad = np.flatnonzero(~mask.any(axis=1))
    if bad.size:
        i = int(bad[0])
        raise DemonstrationError(
            f"transition {i}: {tile_map.cell_of(int(data.s[i]))} -> {tile_map.cell_of(int(data.s_next[i]))} "
            "is impossible: the next cell is not one move (up, right, down, left, stay) away"
        )
    return mask


OBSERVED_MIN_WEIGHT = 0.5
"""A tile type is observed once the transitions leaving its cells weigh at least this much
together: weighted transitions (the E-step of noisy poses) give a cell the person never
stood in a small share of a pose, which is no observation of its tile type."""


def observed_tile_types(tile_map: TileMap, data: Transitions) -> np.ndarray:
    """``observed[k]`` = the demonstrations' states of tile type k weigh at least
    :data:`OBSERVED_MIN_WEIGHT` (one exact transition does); (K,) bool."""
    if not len(data):
        return np.zeros(tile_map.n_tile_types, dtype=bool)
    weight = np.bincount(tile_map.tile_of_state[data.s], weights=data.weight, minlength=tile_map.n_tile_types)
    return np.asarray(weight >= OBSERVED_MIN_WEIGHT)


@dataclass
class Simulation:
    """Demonstrations of the simulated person and how they were produced."""

    transitions: Transitions
    rejected_episodes: int
    pi: np.ndarray


def simulate_demos(
    tile_map: TileMap,
    true_probs: np.ndarray,
    *,
    beta: float,
    gamma: float,
    backup: str = "lse",
    n_demos: int,
    length: int,
    rng: np.random.Generator,
    reject_tile_types: tuple[str, ...] = (),
    max_rejections: int = 10_000,
    task_rewards: np.ndarray | None = None,
) -> Simulation:
    """Episodes of a Boltzmann-rational person under the true dynamics.

    Each episode starts at a uniformly drawn start cell and lasts ``length`` steps.
    Episodes that enter a tile type in ``reject_tile_types`` are discarded and redrawn
    (the thesis's "demonstrations never enter pits"); the number discarded is returned
    so that the survivorship bias can be reported.

    With ``task_rewards`` (T, S) or (T, H, W) each episode first draws its task uniformly from the T
    reward maps and acts on that task's soft-optimal policy (the T policies from one
    batched solve, :func:`~irld_ros.core.planning.soft_value_iteration_tasks`); the
    transitions carry their task, and ``pi`` is then (T * S, 5), task t's policy at
    rows ``t S .. t S + S - 1`` (the states of :func:`~irld_ros.core.tasks.task_union_map`).
    The tasks are drawn from their own stream (:func:`task_stream`), so the starts, actions
    and outcomes use the same draws as without tasks: T copies of one reward map give the
    very episodes of that reward map alone.
    """
    if isinstance(n_demos, bool) or not isinstance(n_demos, int) or n_demos < 1:
        raise ParameterError(f"number of demonstrations must be an integer >= 1, got {n_demos!r}")
    if isinstance(length, bool) or not isinstance(length, int) or length < 1:
        raise ParameterError(f"demonstration length must be an integer >= 1, got {length!r}")
    succ = successors(tile_map)
    tile = tile_map.tile_of_state
    P = state_outcome_probs(true_probs, tile)
    if task_rewards is None:
        pis = soft_value_iteration(tile_map.reward_of_state, P, succ, beta=beta, gamma=gamma, backup=backup).pi[None]
    else:
        R = np.atleast_2d(np.asarray(task_rewards, dtype=np.float64))
        if R.ndim == 3 and R.shape[1:] == tile_map.shape:
            R = R.reshape(R.shape[0], -1)
        if R.shape[1:] != (tile_map.n_states,):
            raise ParameterError(f"task reward maps must be (T, {tile_map.n_states}) for this map, got shape {R.shape}")
        pis = np.stack([vi.pi for vi in soft_value_iteration_tasks(R, P, succ, beta=beta, gamma=gamma, backup=backup)])
    reject = np.array([name in reject_tile_types for name in tile_map.tile_names])
    starts = tile_map.start_states
    parts: list[Transitions] = []
    rejected = 0
    tasks = None if task_rewards is None else task_stream(rng)
    while len(parts) < n_demos:
        task = 0 if tasks is None else int(tasks.integers(pis.shape[0]))
        pi = pis[task]
        s = int(rng.choice(starts))
        ss, aa, nn = [], [], []
        entered = bool(reject[tile[s]])
        for _ in range(length):
            a = int(rng.choice(N_ACTIONS, p=pi[s]))
            o = int(rng.choice(P.shape[2], p=P[s, a]))
            s2 = int(succ[s, o])
            ss.append(s)
            aa.append(a)
            nn.append(s2)
            entered |= bool(reject[tile[s2]])
            s = s2
        if entered:
            rejected += 1
            if rejected > max_rejections:
                raise ParameterError(
                    f"more than {max_rejections} simulated episodes entered {list(reject_tile_types)}; the map does not let the person avoid them"
                )
            continue
        ep = len(parts)
        parts.append(Transitions(np.array(ss), np.array(aa), np.array(nn), np.full(length, ep), task=np.full(length, task)))
    return Simulation(Transitions.concatenate(parts), rejected, pis.reshape(-1, N_ACTIONS))


def task_stream(rng: np.random.Generator) -> np.random.Generator:
    """The generator of the episodes' task draws in :func:`simulate_demos`: a child of
    ``rng`` (``Generator.spawn``, which leaves ``rng``'s own stream where it is), or ``rng``
    itself where it cannot spawn (a generator built without a seed sequence)."""
    try:
        return rng.spawn(1)[0]
    except (AttributeError, TypeError, ValueError):
        return rng


def avoided_tile_types(tile_map: TileMap, true_probs: np.ndarray) -> tuple[str, ...]:
    """The tile types the simulated person never enters: the map's ``avoid`` list, or,
    where the map does not give one, every tile type on which each action stays with
    probability 1 under the true dynamics ``p[k, a, o]`` (a trap: the thesis's pits)."""
    if tile_map.avoid is not None:
        return tuple(tile_map.avoid)
    stuck = np.all(np.isclose(np.asarray(true_probs)[:, :, STAY], 1.0), axis=1)
    return tuple(name for name, is_stuck in zip(tile_map.tile_names, stuck) if is_stuck)


def entry_probability(tile_map: TileMap, true_probs: np.ndarray, pi: np.ndarray, *, length: int, tile_types: tuple[str, ...]) -> float:
    """Probability that an episode from a uniform start enters ``tile_types``.

    Exact: the state distribution is propagated for ``length`` steps with the given
    tile types made absorbing.
    """
    succ = successors(tile_map)
    tile = tile_map.tile_of_state
    P = state_outcome_probs(true_probs, tile)
    absorbing = np.isin(tile, [tile_map.tile_names.index(n) for n in tile_types if n in tile_map.tile_names])
    d: np.ndarray = np.zeros(tile_map.n_states)
    np.add.at(d, tile_map.start_states, 1.0 / len(tile_map.starts))
    entered = float(d[absorbing].sum())
    d[absorbing] = 0.0
    for _ in range(length):
        flow = d[:, None, None] * pi[:, :, None] * P  # (S, A, O)
        d = np.bincount(succ.reshape(-1), weights=flow.sum(axis=1).reshape(-1), minlength=tile_map.n_states)
        entered += float(d[absorbing].sum())
        d[absorbing] = 0.0
    return entered
