"""Built-in maps by name (designed, random, unreachable) or a YAML file path."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bounds import short_repr
from .config import EstimatorConfig
from .demos import Simulation, avoided_tile_types, entry_probability, simulate_demos
from .dynamics import SlipSetting, state_outcome_probs, true_dynamics
from .errors import MapError
from .gridworld import TileMap, successors
from .maps.load import load_map
from .maps.thesis import LAND_SLIP, designed_map, random_tile_map, unreachable_map
from .planning import soft_value_iteration
from .tasks import goal_task_rewards, goals_as_candidates, task_union_map

BUILTIN_MAPS = ("designed", "random", "unreachable")

DEFAULTS = EstimatorConfig()
"""The estimator's defaults, which are also the simulated person's (beta, gamma, backup)."""


@dataclass
class PersonModel:
    """A scenario: the map, its true dynamics and the simulated person's model and data.

    Shared by the experiment harnesses and the bag simulator (``--map --slip --beta
    --gamma --backup --demos --length``).
    """

    map: str = "designed"
    """built-in map name (designed, random, unreachable) or a map YAML path"""
    slip: SlipSetting | None = None
    """slip of the true dynamics: a number for every slip-type tile, or {tile type: slip}
    for exactly those; None = the map's own dynamics section"""
    beta: float = DEFAULTS.beta
    """rationality coefficient of the simulated person (eq. 2.1)"""
    gamma: float = DEFAULTS.gamma
    """discount of the simulated person (eq. 2.8)"""
    backup: str = DEFAULTS.backup
    """soft value backup of the simulated person (eq. 2.3-2.5)"""
    demos: int = 50
    """number of demonstrations (episodes)"""
    length: int = 15
    """steps per demonstration"""
    goal: tuple[float, float, float] | None = None
    """a goal (map-frame x, y in metres, reward) for a nav2 or building map, replacing its goals;
    a bare nav2 map needs it (None = the map's own goals)"""

    def scenario(self, seed: int, goals: tuple[tuple[int, int, float], ...] = ()) -> Scenario:
        """The map (drawn from ``seed`` for ``random``), its true dynamics and demonstrations.

        Demonstrations come from ``np.random.default_rng(10_000 + seed)``; episodes that
        enter a tile type the person avoids (:func:`~.demos.avoided_tile_types`: the map's
        ``avoid``, else the stuck tile types) are redrawn (the thesis's "demonstrations
        never enter pits").  With ``goals`` ((row, col, reward) each) every episode draws
        its goal from them (:func:`~.tasks.goal_task_rewards`: in place of the goals the map
        lists), and the scenario's map is their :func:`~.tasks.task_union_map`; a map with
        candidate goals, or listing several goals (:func:`~.tasks.goals_as_candidates`), draws
        them from its candidates (the fit of ``experiment`` then knows each episode's goal).
        """
        tile_map = resolve_map(
            self.map,
            seed=seed,
            slip=land_slip(self.slip),
            beta=self.beta,
            gamma=self.gamma,
            backup=self.backup,
            length=self.length,
            goal=self.goal,
        )
        true_probs = true_dynamics(tile_map, slip=self.slip)
        reject = avoided_tile_types(tile_map, true_probs)
        if not goals:
            tile_map = goals_as_candidates(tile_map)  # a map listing several goals: each episode is toward one of them
        goals = goals or tile_map.candidates  # a map of candidate goals: each episode is toward one of them
        task_rewards = goal_task_rewards(tile_map, list(goals)) if goals else None
        simulation = simulate_demos(
            tile_map,
            true_probs,
            beta=self.beta,
            gamma=self.gamma,
            backup=self.backup,
            n_demos=self.demos,
            length=self.length,
            rng=np.random.default_rng(10_000 + seed),
            reject_tile_types=reject,
            task_rewards=task_rewards,
        )
        return Scenario(tile_map if task_rewards is None else task_union_map(tile_map, task_rewards), true_probs, simulation)


@dataclass
class Scenario:
    """One seed of a :class:`PersonModel`: the map, its true dynamics ``p[k, a, o]`` and the demonstrations."""

    tile_map: TileMap
    true_probs: np.ndarray
    simulation: Simulation


def land_slip(slip: SlipSetting | None) -> float:
    """The land slip a built-in map is generated with: ``slip``'s, else :data:`LAND_SLIP`."""
    if slip is None:
        return LAND_SLIP
    if isinstance(slip, (int, float)):
        return float(slip)
    return float(slip.get("land", LAND_SLIP))


MAX_PIT_ENTRY = 0.02
"""A random map is accepted when a simulated episode enters a pit with at most this probability."""


def random_map(seed: int, *, beta: float, gamma: float, backup: str, length: int, slip: float, max_tries: int = 500) -> TileMap:
    """A random clustered map on which the simulated person avoids the pits.

    Maps are drawn from ``np.random.default_rng(seed)`` until the exact probability that
    an episode of ``length`` steps enters a pit, under the true dynamics and the
    Boltzmann policy, is at most :data:`MAX_PIT_ENTRY` (thesis 2.3: "the demonstrations
    of the agents do not result in moving into pits").
    """
    rng = np.random.default_rng(seed)
    for _ in range(max_tries):
        try:
            tile_map = random_tile_map(rng, slip=slip)
        except MapError:
            continue
        probs = true_dynamics(tile_map)
        vi = soft_value_iteration(
            tile_map.reward_of_state,
            state_outcome_probs(probs, tile_map.tile_of_state),
            successors(tile_map),
            beta=beta,
            gamma=gamma,
            backup=backup,
            tol=1e-8,
        )
        if entry_probability(tile_map, probs, vi.pi, length=length, tile_types=avoided_tile_types(tile_map, probs)) <= MAX_PIT_ENTRY:
            return tile_map
    raise MapError(f"no random map with pit-entry probability <= {MAX_PIT_ENTRY} found in {max_tries} draws for seed {seed}")


def resolve_map(
    spec: str,
    *,
    seed: int = 0,
    slip: float = LAND_SLIP,
    beta: float = DEFAULTS.beta,
    gamma: float = DEFAULTS.gamma,
    backup: str = DEFAULTS.backup,
    length: int = PersonModel.length,
    goal: tuple[float, float, float] | None = None,
) -> TileMap:
    """A built-in map by name, or a map YAML file by path; ``goal`` as in :func:`~.maps.load.load_map`."""
    if goal is not None and spec in BUILTIN_MAPS:
        raise MapError(f"a goal in metres needs a nav2 or building map; {spec!r} is a built-in grid map")
    if spec == "designed":
        return designed_map(slip=slip)
    if spec == "unreachable":
        return unreachable_map(slip=slip)
    if spec == "random":
        return random_map(seed, beta=beta, gamma=gamma, backup=backup, length=length, slip=slip)
    path = Path(spec)
    try:
        is_file = path.exists()
    except OSError:  # e.g. a name too long for the file system
        is_file = False
    if path.suffix in (".yaml", ".yml") or is_file:
        return load_map(path, goal=goal)
    raise MapError(f"unknown map {short_repr(spec)}: give one of {', '.join(BUILTIN_MAPS)} or a path to a map YAML file")
