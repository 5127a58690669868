"""The one fit entry: the node's updates and ``irld-ros estimate`` call :func:`fit_dynamics`.

A fit is ``make_estimator(config.method).fit(IRLDProblem.create(tile_map, config), data,
warm_start=...)`` (thesis Chapter 2); with pose episodes (noisy poses, the observation
model of :mod:`irld_ros.core.observation`) it is EM over the hidden cells around the very
same fit: up to :data:`EM_ROUNDS` rounds from each of its cold starts (until the evidence
stops rising), or up to :data:`WARM_EM_ROUNDS` from a warm start (online, EM goes on across
updates); with ``estimate_pose_noise`` the noise is estimated by the same EM.
"""

from __future__ import annotations

from collections.abc import Sequence

from .config import EstimatorConfig
from .demos import Transitions
from .errors import ParameterError
from .estimators import Estimate, IRLDProblem, make_estimator
from .geometry import GridGeometry
from .gridworld import TileMap
from .observation import NoisyEpisode, fit_with_pose_noise, noise_evident
from .population import PopulationModel, load_population, population_posterior

EM_ROUNDS = 100
"""Most EM rounds of a cold fit from each start (``observation.fit_with_pose_noise``)."""
WARM_EM_ROUNDS = 3
"""Most EM rounds of a fit warm-started from the last estimate."""


def fit_dynamics(
    tile_map: TileMap,
    config: EstimatorConfig,
    data: Transitions,
    *,
    pose_episodes: Sequence[NoisyEpisode] = (),
    geometry: GridGeometry | None = None,
    pose_noise_std: float = 0.0,
    warm_start: Estimate | None = None,
    estimate_pose_noise: bool = False,
    population: PopulationModel | None = None,
) -> tuple[IRLDProblem, Estimate]:
    """The problem of ``tile_map`` under ``config`` and its estimate from ``data`` (the
    transitions), or, with ``pose_episodes``, by EM over their hidden cells
    (:func:`~irld_ros.core.observation.fit_with_pose_noise`; ``geometry`` places the poses;
    ``estimate_pose_noise``: ``pose_noise_std`` is only the first guess, EM estimates it;
    where the poses show no noise (:func:`~irld_ros.core.observation.noise_evident`) it is
    the plain fit of ``data``, the nearest cells' transitions, at the cost of exact cells).

    ``population`` (or the model file ``config.population_prior`` names) is the robust
    population prior of :mod:`irld_ros.core.population`, applied to the fit of ``data``
    (:func:`~irld_ros.core.population.population_posterior`); a warm start that carries its
    flat fit starts from that."""
    problem, estimate = fit_flat(
        tile_map,
        config,
        data,
        pose_episodes=pose_episodes,
        geometry=geometry,
        pose_noise_std=pose_noise_std,
        warm_start=warm_start.extra.get("flat_estimate", warm_start) if warm_start is not None else None,
        estimate_pose_noise=estimate_pose_noise,
    )
    if population is None and config.population_prior:
        population = load_population(config.population_prior)
    if population is not None:
        if config.method != "ed":
            raise ParameterError(f"a population prior needs method ed, got {config.method!r}")
        estimate = population_posterior(problem, estimate, data, population)
    return problem, estimate


def fit_flat(
    tile_map: TileMap,
    config: EstimatorConfig,
    data: Transitions,
    *,
    pose_episodes: Sequence[NoisyEpisode],
    geometry: GridGeometry | None,
    pose_noise_std: float,
    warm_start: Estimate | None,
    estimate_pose_noise: bool,
) -> tuple[IRLDProblem, Estimate]:
    """:func:`fit_dynamics` with the estimator's own prior only (no population)."""
    problem = IRLDProblem.create(tile_map, config)
    estimator = make_estimator(config.method)
    if not pose_episodes:
        return problem, estimator.fit(problem, data, warm_start=warm_start)
    if geometry is None:
        raise ValueError("a fit over pose episodes needs the grid geometry that places the poses")
    if estimate_pose_noise and not noise_evident(list(pose_episodes), tile_map, geometry):
        estimate = estimator.fit(problem, data, warm_start=warm_start)
        estimate.extra.update(pose_noise_std=0.0, em_rounds=0)
        return problem, estimate
    rounds = WARM_EM_ROUNDS if warm_start is not None else EM_ROUNDS
    estimate = fit_with_pose_noise(
        estimator,
        problem,
        list(pose_episodes),
        geometry=geometry,
        pose_noise_std=pose_noise_std,
        iterations=rounds,
        warm_start=warm_start,
        estimate_noise=estimate_pose_noise,
    )
    return problem, estimate
