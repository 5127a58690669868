"""Noisy poses read from a bag with the observation model (read_demonstrations(pose_noise_std=...))
and fitted by EM over the hidden cells (irld_ros.core.observation)."""

from __future__ import annotations

import pytest

from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.estimate import run_bag
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.core.errors import ParameterError
from irld_ros.interfaces import IMPOSSIBLE_MOVE


@pytest.fixture(scope="module")
def noisy_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("noise") / "noisy.mcap"
    simulate_to_bag(SimulationSettings(map="designed", seed=0, demos=50, pose_noise=0.3), path)
    return path


def test_the_observation_model_keeps_the_steps_whatever_their_nearest_cells(noisy_bag):
    nearest = read_demonstrations(noisy_bag, estimate_pose_noise=False)
    hidden = read_demonstrations(noisy_bag, pose_noise_std=0.3)
    assert nearest.stats.rejected[IMPOSSIBLE_MOVE] > 0 and not nearest.episodes
    steps = sum(len(e.actions) for e in hidden.episodes)
    assert steps > len(hidden.transitions)  # the impossible moves stay in the episodes
    assert hidden.stats.rejected[IMPOSSIBLE_MOVE] == steps - len(hidden.transitions)
    for e in hidden.episodes:
        assert e.points.shape == (len(e.actions) + 1, 2)


def test_em_over_the_cells_fits_like_exact_poses(noisy_bag):
    nearest = run_bag(noisy_bag, estimate_pose_noise=False).result["metrics"]["dynamics_error"]
    hidden = run_bag(noisy_bag, pose_noise_std=0.3).result
    error = hidden["metrics"]["dynamics_error"]
    assert error["observed"] < 0.05 < nearest["observed"]  # land; exact poses give about 0.02
    assert error["unobserved"] < 0.05  # the pit
    assert hidden["data"]["noisy_steps"] > hidden["data"]["transitions"]


def test_by_default_the_noise_is_estimated_from_the_poses(noisy_bag):
    result = run_bag(noisy_bag).result
    error = result["metrics"]["dynamics_error"]
    assert error["observed"] < 0.05 and error["unobserved"] < 0.05
    assert 0.25 < result["data"]["pose_noise_estimated"] < 0.35  # simulated with 0.3 m on 1 m cells


def test_a_negative_pose_noise_is_one_sentence(noisy_bag):
    with pytest.raises(ParameterError, match=r"pose_noise_std must be a finite number >= 0 \(m\), got -1"):
        read_demonstrations(noisy_bag, pose_noise_std=-1)
