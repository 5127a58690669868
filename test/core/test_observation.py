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


@pytest.mark.parametrize("wrap", [True, False])
def test_the_compiled_e_step_equals_the_numpy_one(wrap):
    """:func:`e_step` with kernels numba (all episodes' forward-backward in one compiled pass,
    sparse moves) against the numpy reference: the same transitions in the same order, weights,
    certainties, evidence and noise statistics to 1e-12, with observed and unobserved actions,
    poses of their own std and of the model's."""
    pytest.importorskip("numba")
    from irld_ros.core.demos import UNOBSERVED_ACTION
    from irld_ros.core.dynamics import true_dynamics
    from irld_ros.core.maps.thesis import random_tile_map
    from irld_ros.core.observation import e_step, e_step_reference

    rng = np.random.default_rng(11)
    tm = random_tile_map(rng, shape=(12, 9), n_goals=2, n_starts=8, wrap=wrap)
    geometry = GridGeometry(*tm.shape)
    problem = IRLDProblem.create(tm, EstimatorConfig())
    probs = true_dynamics(tm)
    pi = problem.solve(probs).pi
    episodes = []
    for _ in range(12):
        r, c = rng.integers(0, tm.shape[0]), rng.integers(0, tm.shape[1])
        cells = [(r, c)]
        for _ in range(8):
            dr, dc = [(-1, 0), (0, 1), (1, 0), (0, -1), (0, 0)][rng.integers(5)]
            cells.append((int(np.clip(cells[-1][0] + dr, 0, tm.shape[0] - 1)), int(np.clip(cells[-1][1] + dc, 0, tm.shape[1] - 1))))
        centres = np.array([geometry.cell_center(*cell) for cell in cells])
        actions = rng.integers(0, 5, size=8)
        actions[rng.random(8) < 0.4] = UNOBSERVED_ACTION
        stds = np.where(rng.random(9) < 0.3, 0.5, np.nan)
        episodes.append(NoisyEpisode(centres + rng.normal(0.0, 0.4, centres.shape), actions, stds, rng.uniform(0.5, 1.5, 8)))
    chains = pose_chains(episodes, tile_map=tm, geometry=geometry, pose_noise_std=0.4)
    ref = e_step_reference(chains, tile_map=tm, probs=probs, pi=pi)
    jit = e_step(chains, tile_map=tm, probs=probs, pi=pi, kernels="numba")
    for name in ("s", "a", "s_next", "episode", "task"):
        assert np.array_equal(getattr(jit.transitions, name), getattr(ref.transitions, name)), name
    assert len(ref.certainty) > 100 and np.any(ref.certainty < 0.9)
    assert np.allclose(jit.transitions.weight, ref.transitions.weight, rtol=1e-12, atol=0)
    assert np.allclose(jit.certainty, ref.certainty, rtol=1e-12, atol=0)
    assert jit.log_evidence == pytest.approx(ref.log_evidence, rel=1e-12)
    assert jit.squared_distance == pytest.approx(ref.squared_distance, rel=1e-12)
    assert jit.model_poses == ref.model_poses


def test_transitions_accepted_without_their_poses_are_their_cells():
    """Records whose poses were not kept (accepted before an observation model read them, or
    from a log of the old format) carry NaN poses: they read as garbage cells on a wrapping
    map, and with the noise told the fit failed ("no candidate cell of the pose is one move
    from the last ones")."""
    import warnings

    from irld_ros.core.fit import fit_dynamics
    from irld_ros.core.metrics import tv_distance
    from irld_ros.core.observation import episodes_of_transitions, noise_evident
    from irld_ros.node.buffers import TransitionRecord

    sc = PersonModel(map="designed", demos=12, length=12).scenario(0)
    t = sc.simulation.transitions
    records = [TransitionRecord(i, int(t.s[i]), int(t.a[i]), int(t.s_next[i]), int(t.episode[i]), i) for i in range(len(t))]
    geometry = GridGeometry(*sc.tile_map.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NaN cast to a cell
        episodes = episodes_of_transitions(records, geometry=geometry)
        assert not noise_evident(episodes, sc.tile_map, geometry)
    assert len(episodes) == t.n_episodes and sum(len(e.actions) for e in episodes) == len(t)
    cells = [geometry.cell_of(x, y) for e in episodes for x, y in e.points[:1]]
    assert cells == [divmod(int(t.s[np.flatnonzero(t.episode == ep)[0]]), sc.tile_map.shape[1]) for ep in np.unique(t.episode)]
    # gamma held: the told path refits from the plain fit (EM), and with gamma free on these 12
    # episodes L-BFGS's two stopping points differ by 0.1 nats of J along the unentered pits
    config = EstimatorConfig(estimate_gamma=False)
    _, plain = fit_dynamics(sc.tile_map, config, t)
    _, told = fit_dynamics(sc.tile_map, config, t, pose_episodes=episodes, geometry=geometry, pose_noise_std=0.3)
    assert tv_distance(told.probs, plain.probs).max() < 1e-6
    np.testing.assert_array_equal(told.action_identifiable, plain.action_identifiable)
