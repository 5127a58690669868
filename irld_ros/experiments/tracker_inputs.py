"""What real trackers give the estimator: input classes of the calibration study.

A simulated person's episodes (cells and intended actions, :func:`~irld_ros.core.demos.simulate_demos`)
are turned into what a tracker would deliver, then fitted by the one fit entry
(:func:`~irld_ros.core.fit.fit_dynamics`) exactly as ``irld-ros estimate`` and the node
fit them:

- ``exact``: every cell and every intended action (a joystick, an exoskeleton);
- ``pose-only``: the cells without the actions (a person tracker);
- ``noise-<sd>``: each pose at its cell's centre plus isotropic Gaussian noise of
  ``sd`` cell widths, actions known, the noise told to the fit (``pose_noise_std``, the
  observation model of :mod:`irld_ros.core.observation`);
- ``noise-<sd>-untold``: the same poses, the fit not told: the noise estimated from the
  data (``estimate_pose_noise``);
- ``pose-only-noise-<sd>``: noisy poses without actions, the noise told;
- ``rate-<hz>`` (before any of the above but ``exact``: ``rate-20``, ``rate-20-noise-0.2``,
  ``pose-only-rate-30``): a tracker at ``hz`` poses a second (a multiple of the person's
  2 steps a second) on its own clock, seeing the person walk from cell centre to cell
  centre between steps that come irregularly (each period within :data:`STEP_JITTER` of
  0.5 s), so the step a thinned pose stands for can be part-way along a move.  These go the way of a recording: written to a bag by the simulator
  (:func:`~irld_ros.bags.simulate.write_simulation`), read back by the bag reader with
  ``step_period`` 0.5 s (:func:`~irld_ros.bags.demonstrations.read_demonstrations`, the
  node's pairing and thinning) and fitted as ``irld-ros estimate`` fits a bag;
- ``goals-<n>`` and ``goals-<n>-candidates``: the same person on the same map, its episodes
  each toward one of ``n`` goals (the map's and ``n - 1`` more land cells): these are other
  episodes than the other classes' (drawn from the seed's goal stream), written to a bag
  with each episode's ``goal`` (known) or with only the ``goal_candidates`` (hidden among
  them), read back and fitted as ``irld-ros estimate`` does (:func:`fit_with_goals`).

The noise draws come from their own generator (seeded by the seed and the input name), so
every class of a seed sees the same person and the same episodes.
"""

from __future__ import annotations

import tempfile
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..bags.demonstrations import BagDemonstrations, read_demonstrations
from ..bags.estimate import fit_demonstrations
from ..bags.simulate import SimulationSettings, write_simulation
from ..core.config import EstimatorConfig
from ..core.demos import UNOBSERVED_ACTION, Simulation, Transitions, empty_transitions, simulate_demos
from ..core.errors import ParameterError
from ..core.estimators import Estimate
from ..core.fit import fit_dynamics
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..core.observation import NoisyEpisode, nearest_transitions
from ..core.pairing import PairingSettings
from ..core.tasks import goal_free_rewards, goal_task_rewards

INPUTS = (
    "exact",
    "pose-only",
    "noise-0.2",
    "noise-0.4",
    "noise-0.5",
    "noise-0.4-untold",
    "pose-only-noise-0.4",
    "rate-10",
    "rate-30-noise-0.2",
    "pose-only-rate-20",
    "goals-3",
    "goals-3-candidates",
)
"""The input classes (module docstring)."""
STEP_RATE = 2.0
"""The simulated person's steps per second (``irld-ros simulate``'s default sample rate)."""
MAX_GOALS = 5
"""The most goals of a goals class."""
GOAL_REWARD = 10.0
"""The reward of each goal of a goals class (the calibration map's own goal has it too)."""
STEP_JITTER = 0.1
"""The person's step periods of the rate classes vary by this fraction (``period_jitter``)."""
MAX_RATE = 60.0
"""The fastest tracker of the rate classes (Hz)."""


@dataclass(frozen=True)
class TrackerInput:
    """How a tracker reports an episode: with or without the intended actions, the pose
    noise (cell widths), whether the fit is told it, and the tracker's pose rate (Hz, 0 =
    one pose per step)."""

    actions: bool = True
    noise: float = 0.0
    told: bool = True
    rate: float = 0.0
    goals: int = 0
    hidden: bool = False

    @staticmethod
    def parse(name: str) -> TrackerInput:
        """The input class ``name`` (one of :data:`INPUTS`, or the same pattern with another noise)."""
        if name.startswith("goals-"):
            n, _, how = name[len("goals-") :].partition("-")
            if not n.isdigit() or not 2 <= int(n) <= MAX_GOALS or how not in ("", "candidates"):
                raise ParameterError(f"a goals class is goals-<2..{MAX_GOALS}> or goals-<n>-candidates, got {name!r}")
            return TrackerInput(goals=int(n), hidden=how == "candidates")
        rest, actions, rate = name, True, 0.0
        if rest.startswith("pose-only"):
            actions, rest = False, rest[len("pose-only") :].lstrip("-")
        if rest.startswith("rate-"):
            hz, _, rest = rest[len("rate-") :].partition("-")
            try:
                rate = float(hz)
            except ValueError:
                raise ParameterError(f"tracker input must be one of {', '.join(INPUTS)}, got {name!r}") from None
            if not (STEP_RATE <= rate <= MAX_RATE and float(rate / STEP_RATE).is_integer()):
                raise ParameterError(f"tracker rate must be a multiple of {STEP_RATE:g} Hz up to {MAX_RATE:g} Hz, got {hz!r}")
        if rest == "" or (rest == "exact" and rate == 0.0):
            return TrackerInput(actions=actions, rate=rate)
        told = not rest.endswith("-untold")
        rest = rest.removesuffix("-untold")
        if not rest.startswith("noise-"):
            raise ParameterError(f"tracker input must be one of {', '.join(INPUTS)}, got {name!r}")
        try:
            noise = float(rest[len("noise-") :])
        except ValueError:
            raise ParameterError(f"tracker input must be one of {', '.join(INPUTS)}, got {name!r}") from None
        if not 0.0 < noise <= 2.0:
            raise ParameterError(f"tracker noise must be in (0, 2] cell widths, got {noise!r}")
        if not told and not actions:
            raise ParameterError("a pose-only input with noise the fit is not told is not a class of the study")
        return TrackerInput(actions=actions, noise=noise, told=told, rate=rate)


def episode_cells(data: Transitions) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each episode's cells ``s_0 .. s_L`` and actions ``a_0 .. a_{L-1}`` from consecutive transitions."""
    out = []
    for e in np.unique(data.episode):
        i = np.flatnonzero(data.episode == e)
        if np.any(data.s_next[i[:-1]] != data.s[i[1:]]):
            raise ParameterError(f"episode {int(e)}: its transitions are not consecutive")
        out.append((np.append(data.s[i], data.s_next[i[-1]]), data.a[i]))
    return out


def noisy_episodes(tile_map: TileMap, data: Transitions, *, noise: float, actions: bool, rng: np.random.Generator) -> list[NoisyEpisode]:
    """Each episode's poses: the cell centres (1 m cells) plus ``N(0, noise^2)`` per axis."""
    W = tile_map.shape[1]
    geometry = grid_geometry(tile_map)
    episodes = []
    for cells, acts in episode_cells(data):
        r, c = np.divmod(cells, W)
        centres = np.array([geometry.cell_center(int(i), int(j)) for i, j in zip(r, c)], dtype=np.float64)
        points = centres + rng.normal(0.0, noise, centres.shape) if noise > 0 else centres
        episodes.append(NoisyEpisode(points, acts if actions else np.full(acts.shape, UNOBSERVED_ACTION)))
    return episodes


def grid_geometry(tile_map: TileMap) -> GridGeometry:
    """The study's geometry: 1 m cells, origin at the grid's corner."""
    H, W = tile_map.shape
    return GridGeometry(height=H, width=W, resolution=1.0)


def noise_stream(seed: int, name: str) -> np.random.Generator:
    """The generator of one (seed, input class)'s pose noise (module docstring)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def fit_input(
    tile_map: TileMap,
    config: EstimatorConfig,
    data: Transitions,
    name: str,
    seed: int,
    *,
    simulation: tuple[np.ndarray, Simulation] | None = None,
) -> Estimate:
    """The estimate the package publishes for ``data`` delivered as input class ``name``;
    a rate class needs the ``(true_probs, simulation)`` that made ``data`` (its bag records them)."""
    spec = TrackerInput.parse(name)
    if spec.goals:
        raise ParameterError(f"tracker input {name!r} draws its own episodes: fit it with fit_with_goals")
    if spec.rate > 0:
        if simulation is None:
            raise ParameterError(f"tracker input {name!r} is written to a bag, which needs the simulation of the data")
        return fit_recorded(tile_map, config, *simulation, spec, seed)
    if spec.noise == 0.0:
        return fit_dynamics(tile_map, config, data if spec.actions else data.without_actions())[1]
    episodes = noisy_episodes(tile_map, data, noise=spec.noise, actions=spec.actions, rng=noise_stream(seed, name))
    geometry = grid_geometry(tile_map)
    return fit_dynamics(
        tile_map,
        config,
        nearest_transitions(episodes, tile_map, geometry) if not spec.told else empty_transitions(),
        pose_episodes=episodes,
        geometry=geometry,
        pose_noise_std=spec.noise if spec.told else 0.0,
        estimate_pose_noise=not spec.told,
    )[1]


def fit_recorded(
    tile_map: TileMap, config: EstimatorConfig, true_probs: np.ndarray, simulation: Simulation, spec: TrackerInput, seed: int
) -> Estimate:
    """A rate class (module docstring): the simulation written to a bag at ``spec.rate`` Hz,
    read back with the node's pairing at the person's step period and fitted with ``config``."""
    settings = SimulationSettings(
        seed=seed,
        sample_rate=STEP_RATE,
        pose_rate=spec.rate,
        period_jitter=STEP_JITTER,
        pose_noise=spec.noise,
        resolution=grid_geometry(tile_map).resolution,
    )
    demos = recorded(
        settings,
        tile_map,
        true_probs,
        simulation,
        pairing=PairingSettings(step_period=1.0 / STEP_RATE, pose_only=not spec.actions),
        pose_noise_std=spec.noise if spec.told else 0.0,
        estimate_pose_noise=not (spec.told and spec.noise > 0),
    )
    return fit_demonstrations(demos, config)[1]


def recorded(
    settings: SimulationSettings, tile_map: TileMap, true_probs: np.ndarray, simulation: Simulation, **read: Any
) -> BagDemonstrations:
    """``simulation`` written to a bag as ``settings`` observe it, and read back on ``tile_map``
    by the bag reader (``read``: its options) as ``irld-ros estimate`` reads a bag."""
    with tempfile.TemporaryDirectory(prefix="irld-recorded-") as tmp:
        path = Path(tmp) / "recorded.mcap"
        write_simulation(settings, tile_map, true_probs, simulation, path, compression="none")
        return read_demonstrations(path, tile_map=tile_map, **read)


def draw_goals(tile_map: TileMap, n: int, rng: np.random.Generator) -> tuple[tuple[int, int, float], ...]:
    """The map's goal (its largest reward) and ``n - 1`` other land cells that are no start cell."""
    H, W = tile_map.shape
    first = int(np.argmax(tile_map.reward_of_state))
    starts = set(tile_map.start_states.tolist())
    land = [s for s in np.flatnonzero(tile_map.tile_of_state == 0).tolist() if s != first and s not in starts]
    if len(land) < n - 1:
        raise ParameterError(f"{tile_map.name}: {len(land)} free land cells for {n - 1} more goals")
    picks = [first, *rng.choice(land, size=n - 1, replace=False).tolist()]
    return tuple((int(s) // W, int(s) % W, GOAL_REWARD) for s in picks)


def fit_with_goals(
    tile_map: TileMap,
    config: EstimatorConfig,
    true_probs: np.ndarray,
    spec: TrackerInput,
    seed: int,
    *,
    person: tuple[float, float],
    demos: int,
    length: int,
    reject: tuple[str, ...],
) -> tuple[Estimate, Transitions]:
    """A goals class (module docstring): the estimate, and the simulated transitions it came
    from (the truth's data, to class the pairs by).  ``person`` = (beta, gamma)."""
    rng = noise_stream(seed, f"goals-{spec.goals}")
    goals = draw_goals(tile_map, spec.goals, rng)
    listed = replace(tile_map, goals=goals[:1])  # the map lists its own goal, which each episode's replaces
    simulation = simulate_demos(
        listed,
        true_probs,
        beta=person[0],
        gamma=person[1],
        n_demos=demos,
        length=length,
        rng=rng,
        reject_tile_types=reject,
        task_rewards=goal_task_rewards(listed, list(goals)),
    )
    shown = replace(listed, rewards=goal_free_rewards(listed), goals=(), candidates=goals) if spec.hidden else listed
    settings = SimulationSettings(seed=seed, sample_rate=STEP_RATE, goals_per_episode=() if spec.hidden else goals)
    return fit_demonstrations(recorded(settings, shown, true_probs, simulation), config)[1], simulation.transitions
