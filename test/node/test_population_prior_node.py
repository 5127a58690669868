"""The node's update applies the ``population_prior`` parameter (no DDS: the worker's fit)."""

from __future__ import annotations

import numpy as np

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import slip_table, stuck_table, true_dynamics
from irld_ros.core.fit import fit_dynamics
from irld_ros.core.gridworld import ACTIONS
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.population import CONCENTRATION_MAX, Component, PopulationModel, PopulationRow, save_population
from irld_ros.node.worker import UpdateJob, fit_job


def test_an_update_with_population_prior_set_publishes_the_population_posterior(tmp_path):
    tile_map = designed_map()
    tables = {"land": slip_table(0.2), "pit": stuck_table()}
    rows = {
        n: {a: PopulationRow(50, (Component(1.0, (t[i] + 1e-3) / 1.005, CONCENTRATION_MAX),)) for i, a in enumerate(ACTIONS)}
        for n, t in tables.items()
    }
    path = save_population(PopulationModel(50, rows), tmp_path / "population.yaml")
    data = simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=5.0,
        gamma=0.9,
        n_demos=3,
        length=15,
        rng=np.random.default_rng(4),
        reject_tile_types=("pit",),
    ).transitions
    job = UpdateJob(0, tile_map, EstimatorConfig(population_prior=str(path)), data, len(data) - 1, 0, len(data))
    estimate = fit_job(job)
    _, flat = fit_dynamics(tile_map, EstimatorConfig(), data)
    assert np.asarray(estimate.extra["population"]["taken"])[0].any()
    assert estimate.identifiable[0] and not flat.identifiable[0]
    warm = fit_job(UpdateJob(1, tile_map, job.config, data, len(data) - 1, 0, len(data), warm_start=estimate))
    np.testing.assert_array_equal(warm.action_identifiable, estimate.action_identifiable)
