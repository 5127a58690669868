"""Shared fixtures: small seeded problems and demonstrations."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.estimators import IRLDProblem
from irld_ros.core.maps.thesis import designed_map


@pytest.fixture(scope="session")
def designed_simulation():
    """The designed map, its true dynamics and the simulation of 50 demonstrations (seed 0)."""
    tile_map = designed_map()
    probs = true_dynamics(tile_map)
    sim = simulate_demos(
        tile_map, probs, beta=5.0, gamma=0.9, n_demos=50, length=15, rng=np.random.default_rng(0), reject_tile_types=("pit",)
    )
    return tile_map, probs, sim


@pytest.fixture(scope="session")
def designed(designed_simulation):
    """The designed map, its true dynamics and 50 demonstrations (seed 0)."""
    tile_map, probs, sim = designed_simulation
    return tile_map, probs, sim.transitions


@pytest.fixture
def problem(designed):
    """The designed-map problem with default settings."""
    return IRLDProblem.create(designed[0], EstimatorConfig())


@pytest.fixture(scope="session")
def results_run_keys():
    """What every run record of an experiment's results.json must carry (issue 2)."""
    return (
        "method",
        "seed",
        "dynamics_error",
        "prior_shift",
        "q_error",
        "policy_kl",
        "log_likelihood",
        "wall_time_s",
        "theta_probs",
        "identifiable",
    )
