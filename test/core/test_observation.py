"""Noisy poses (irld_ros.core.observation): forward-backward over candidate cells, EM."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators.base import IRLDProblem
from irld_ros.core.estimators.methods import make_estimator
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.metrics import tile_tv
from irld_ros.core.observation import NoisyEpisode, candidates, fit_with_pose_noise, forward_backward, pose_chains
from irld_ros.core.scenarios import PersonModel


def test_forward_backward_matches_enumeration():
    rng = np.random.default_rng(0)
    sizes = [2, 3, 2, 3]
    log_obs = [rng.normal(size=n) for n in sizes]
    moves = [rng.random((a, b)) for a, b in zip(sizes, sizes[1:])]
    gamma, xi, log_evidence = forward_backward(log_obs, moves)
    joint = np.zeros(sizes)
    for path in itertools.product(*(range(n) for n in sizes)):
        p = np.prod([np.exp(log_obs[t][i]) for t, i in enumerate(path)]) / sizes[0]
        joint[path] = p * np.prod([moves[t][path[t], path[t + 1]] for t in range(len(sizes) - 1)])
    assert log_evidence == pytest.approx(np.log(joint.sum()))
    joint /= joint.sum()
    assert np.allclose(gamma[1], joint.sum(axis=(0, 2, 3)))
    assert np.allclose(xi[2], joint.sum(axis=(0, 1)))


def test_em_over_noisy_poses_recovers_the_noise_free_fit():
    person = PersonModel(map="designed", demos=50)
    sc = person.scenario(0)
    tm, d = sc.tile_map, sc.simulation.transitions
    geometry = GridGeometry(*tm.shape)
    rng = np.random.default_rng(7)
    episodes = []
    for e in np.unique(d.episode):
        rows = np.flatnonzero(d.episode == e)
        states = [*d.s[rows], int(d.s_next[rows[-1]])]
        centres = np.array([geometry.cell_center(*tm.cell_of(int(s))) for s in states])
        episodes.append(NoisyEpisode(centres + rng.normal(0.0, 0.3, centres.shape), d.a[rows]))
    problem = IRLDProblem.create(tm, EstimatorConfig(beta=person.beta, gamma=person.gamma, backup=person.backup))
    estimate = fit_with_pose_noise(make_estimator("ed"), problem, episodes, geometry=geometry, pose_noise_std=0.3)
    error = dict(zip(tm.tile_names, tile_tv(estimate.probs, sc.true_probs)))
    assert error["land"] <= 0.06 and error["pit"] <= 0.10


def test_the_noise_must_be_positive():
    tm = PersonModel(map="designed").scenario(0).tile_map
    with pytest.raises(ParameterError, match=r"pose_noise_std must be a finite number > 0 \(m\), got 0"):
        pose_chains([], tile_map=tm, geometry=GridGeometry(*tm.shape), pose_noise_std=0)


def test_on_a_wrapping_map_a_cell_across_the_edge_is_a_candidate():
    tm = PersonModel(map="designed").scenario(0).tile_map  # 7 x 7, wraps
    states, log_obs = candidates(np.array([0.1, 3.5]), GridGeometry(*tm.shape), tm, 0.3)
    near = dict(zip(states.tolist(), log_obs.tolist()))
    assert tm.state_of(3, 6) in near and tm.state_of(3, 0) in near  # x = 0.1: col 0, and col 6 across the edge
    assert near[tm.state_of(3, 0)] > near[tm.state_of(3, 6)]
