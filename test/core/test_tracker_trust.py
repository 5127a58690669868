"""Trust under real trackers: EM over noisy poses, the noise estimated, the missing
information of uncertain cells, the likelihood-ratio check at the boundary."""

from __future__ import annotations

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import Transitions
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.estimators.ed import boundary_ambiguity
from irld_ros.core.fit import fit_dynamics
from irld_ros.core.gridworld import STAY
from irld_ros.core.metrics import tv_distance
from irld_ros.core.observation import CAPABLE_START_SHARES, MIN_POSE_STD, EStep, missing_information, noise_update
from irld_ros.experiments.calibration import calibration_scenario, variant_config
from irld_ros.experiments.tracker_inputs import TrackerInput, episode_cells, fit_input, grid_geometry, noise_stream, noisy_episodes


def test_input_classes_parse_and_bad_names_are_refused():
    assert TrackerInput.parse("exact") == TrackerInput()
    assert TrackerInput.parse("pose-only") == TrackerInput(actions=False)
    assert TrackerInput.parse("noise-0.4-untold") == TrackerInput(noise=0.4, told=False)
    assert TrackerInput.parse("pose-only-noise-0.2") == TrackerInput(actions=False, noise=0.2)
    assert TrackerInput.parse("rate-20") == TrackerInput(rate=20.0)
    assert TrackerInput.parse("pose-only-rate-30-noise-0.2") == TrackerInput(actions=False, noise=0.2, rate=30.0)
    for bad in ("noisy", "noise-x", "noise-0", "pose-only-noise-0.4-untold", "rate-15", "rate-x", "rate-1", "rate-10-exact"):
        with pytest.raises(ParameterError):
            TrackerInput.parse(bad)


def test_noisy_episodes_are_the_simulated_cells_plus_noise():
    sc = calibration_scenario(5000, demos=6, length=8, quick=True)
    data = sc.simulation.transitions
    cells = episode_cells(data)
    assert sum(len(a) for _, a in cells) == data.s.size
    exact = noisy_episodes(sc.tile_map, data, noise=0.0, actions=True, rng=noise_stream(5000, "exact"))
    geo = grid_geometry(sc.tile_map)
    for (c, a), ep in zip(cells, exact):
        back = [geo.cell_of(x, y) for x, y in ep.points]
        assert [r * sc.tile_map.shape[1] + col for r, col in back] == c.tolist()
        np.testing.assert_array_equal(ep.actions, a)
    noisy = noisy_episodes(sc.tile_map, data, noise=0.3, actions=False, rng=noise_stream(5000, "x"))
    offsets = np.concatenate([n.points - e.points for n, e in zip(noisy, exact)])
    assert 0.25 < offsets.std() < 0.35
    assert all(np.all(ep.actions == -1) for ep in noisy)


def _step(weights: list[float], certainty: list[float], a: list[int]) -> EStep:
    n = len(weights)
    z = np.zeros(n, dtype=np.int64)
    return EStep(Transitions(z, np.array(a), z, z, np.array(weights)), 0.0, 0.0, 0, np.array(certainty))


def test_a_step_split_over_two_cells_counts_as_half_a_transition():
    sc = calibration_scenario(5000, demos=2, length=4, quick=True)
    K = sc.tile_map.n_tile_types
    certain = missing_information(_step([1.0, 1.0], [1.0, 1.0], [0, 0]), sc.tile_map)
    np.testing.assert_array_equal(certain, np.ones((K, 5)))
    split = missing_information(_step([0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [1, 1, 0]), sc.tile_map)
    k = sc.tile_map.tile_of_state[0]
    assert split[k, 1] == pytest.approx(2.0) and split[k, 0] == pytest.approx(1.0)
    latent = missing_information(_step([0.5, 0.5], [0.5, 0.5], [-1, -1]), sc.tile_map)
    np.testing.assert_allclose(latent[k], 2.0)


def test_the_noise_update_is_the_posterior_mean_squared_distance():
    assert noise_update(EStep(_step([], [], []).transitions, 0.0, 8.0, 4), 0.3) == pytest.approx(1.0)
    assert noise_update(EStep(_step([], [], []).transitions, 0.0, 0.0, 4), 0.3) == MIN_POSE_STD
    assert noise_update(EStep(_step([], [], []).transitions, 0.0, 0.0, 0), 0.3) == 0.3


def test_em_estimates_the_noise_and_leaves_the_nearest_cell_basin():
    """Seed 5004 at 0.4 cell widths: EM from the nearest-cell fit alone ended 170 nats of
    evidence below the truth with land's moves estimated as "up" (mean TV 0.45)."""
    sc = calibration_scenario(5004, demos=30, length=15)
    config = variant_config("ed", sc)
    data = sc.simulation.transitions
    for name in ("noise-0.4", "noise-0.4-untold"):
        est = fit_input(sc.tile_map, config, data, name, 5004)
        land = sc.tile_map.tile_names.index("land")
        assert tv_distance(est.probs[land, :4], sc.true_probs[land, :4]).mean() < 0.15, name  # was 0.45
        starts = est.extra["em_start_evidence"]
        assert len(starts) == 2 + len(CAPABLE_START_SHARES) and est.extra["em_evidence"] == max(starts)
        if name.endswith("untold"):
            assert 0.3 < est.extra["pose_noise_std"] < 0.5


@pytest.mark.parametrize(("seed", "noise", "action"), [(5011, 0.5, 2), (3001, 0.4, 3)])
def test_em_runs_to_the_optimum_a_start_at_the_truth_reaches(seed, noise, action):
    """Seed 5011 at 0.5 cell widths: 12 EM rounds from the nearest-cell fit ended 30 nats
    of evidence below where EM from the true dynamics ends (land's "down" at down 0.41 /
    left 0.38 against 0.8 / 0.1, claimed at std 0.097); the nearest start alone, run to
    convergence, ends 9 nats below it, the capable start at 0.6 reaches it.  Seed 3001 at 0.4:
    every start but the capable one at 0.9 ended 4-8 nats below it (land's "left" claimed
    at left 0.47 / up 0.29 against 0.8 / 0.1, beta 124 for 5)."""
    from irld_ros.core.observation import EMPath, pose_chains

    sc = calibration_scenario(seed, demos=30, length=15)
    config = variant_config("ed", sc)
    name = f"noise-{noise}"
    est = fit_input(sc.tile_map, config, sc.simulation.transitions, name, seed)
    episodes = noisy_episodes(sc.tile_map, sc.simulation.transitions, noise=noise, actions=True, rng=noise_stream(seed, name))
    problem = IRLDProblem.create(sc.tile_map, config.with_updates(max_iter=30, uncertainty="none"))
    chains = pose_chains(episodes, tile_map=sc.tile_map, geometry=grid_geometry(sc.tile_map), pose_noise_std=noise)
    path = EMPath(make_estimator("ed"), problem, episodes, grid_geometry(sc.tile_map), False)
    truth = path.run(sc.true_probs, problem.solve(sc.true_probs).pi, None, noise, chains, 100)
    assert est.extra["em_evidence"] >= truth.step.log_evidence - 1.0
    land = sc.tile_map.tile_names.index("land")
    assert abs(est.probs[land, action, action] - truth.estimate.probs[land, action, action]) < 0.05


def test_em_paths_the_evidence_does_not_tell_apart_withhold_where_they_differ():
    from types import SimpleNamespace

    from irld_ros.core.observation import EMRun, em_ambiguity

    sc = calibration_scenario(5000, demos=2, length=4, quick=True)
    problem = IRLDProblem.create(sc.tile_map, EstimatorConfig())
    probs = np.tile(np.eye(5), (sc.tile_map.n_tile_types, 1, 1))
    moved = probs.copy()
    moved[0, 1] = [0.0, 0.7, 0.3, 0.0, 0.0]  # TV 0.3 on (0, right)

    def run(evidence: float, p: np.ndarray) -> EMRun:
        return EMRun(SimpleNamespace(log_evidence=evidence), SimpleNamespace(probs=p), 0.3, 5, [])  # type: ignore[arg-type]

    best = run(-100.0, probs)
    near = em_ambiguity(problem, probs, best, [best, run(-101.5, moved)])
    assert near[0, 1] and near.sum() == 1
    assert not em_ambiguity(problem, probs, best, [best, run(-102.0, moved)]).any()  # excluded by 2 nats
    loose = IRLDProblem.create(sc.tile_map, EstimatorConfig(identifiable_std=1.0))
    assert not em_ambiguity(loose, probs, best, [best, run(-101.5, moved)]).any()


def test_exact_cells_estimate_no_noise():
    sc = calibration_scenario(5001, demos=10, length=10, quick=True)
    episodes = noisy_episodes(sc.tile_map, sc.simulation.transitions, noise=0.0, actions=True, rng=noise_stream(0, "exact"))
    z = np.zeros(0, dtype=np.int64)
    _, est = fit_dynamics(
        sc.tile_map,
        EstimatorConfig(),
        Transitions(z, z, z, z, np.zeros(0)),
        pose_episodes=episodes,
        geometry=grid_geometry(sc.tile_map),
        estimate_pose_noise=True,
    )
    assert est.extra["pose_noise_std"] < 0.05


def stuck_everywhere() -> tuple[IRLDProblem, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A quick map's problem with every tile type estimated stuck, tile type 1's moves
    flagged and no transitions: ``(problem, probs, theta, flags, counts)``."""
    sc = calibration_scenario(5000, demos=2, length=4, quick=True)
    problem = IRLDProblem.create(sc.tile_map, EstimatorConfig())
    K = sc.tile_map.n_tile_types
    probs = np.full((K, 5, 5), 1e-4)
    probs[:, :, STAY] = 1.0
    theta = np.log(probs / probs.sum(axis=2, keepdims=True))
    flags = np.zeros((K, 5), bool)
    flags[1, :4] = True
    return problem, probs, theta, flags, np.zeros((K, 5))


def test_the_boundary_check_withholds_a_saturated_pair_that_j_barely_pins():
    problem, probs, theta, flags, counts = stuck_everywhere()
    flat = boundary_ambiguity(problem, lambda t: 0.0, theta, flags, counts)
    np.testing.assert_array_equal(flat, flags)  # J flat: nothing the Laplace std says holds

    def steep(t: np.ndarray) -> float:
        p = np.exp(t - t.max(axis=2, keepdims=True))
        p /= p.sum(axis=2, keepdims=True)
        return float(-1000.0 * np.abs(p - probs / probs.sum(axis=2, keepdims=True)).sum())

    assert not boundary_ambiguity(problem, steep, theta, flags, counts).any()
    many = np.full(counts.shape, 500.0)
    assert not boundary_ambiguity(problem, lambda t: 0.0, theta, flags, many).any()  # counts pin them


def test_a_tile_type_j_excludes_with_the_rest_held_is_tried_again_at_its_profile():
    problem, probs, theta, flags, counts = stuck_everywhere()
    moved = lambda t: float(-3.0 * np.any(t[1] != theta[1]))  # noqa: E731  every probe 3 nats below the fit
    asked: list[np.ndarray] = []

    def profile(t: np.ndarray, held: np.ndarray, gain: float) -> float:
        asked.append(held.copy())
        return moved(t) + gain

    assert not boundary_ambiguity(problem, moved, theta, flags, counts).any()  # the rest held: excluded
    assert not boundary_ambiguity(problem, moved, theta, flags, counts, profile=lambda t, h: profile(t, h, 0.5)).any()
    assert asked and asked[-1][1].all() and not np.delete(asked[-1], 1, axis=0).any()  # the whole type held, the rest free
    explained = boundary_ambiguity(problem, moved, theta, flags, counts, profile=lambda t, h: profile(t, h, 2.0))
    np.testing.assert_array_equal(explained, flags)  # re-fitted, the rest explains the data within 1.92 nats


def test_pose_only_an_avoided_type_other_types_and_beta_can_explain_is_not_claimed():
    """Test seed 5007, pose-only, 5 episodes: mud (P(move) 0.3) never entered, claimed stuck at
    std 0.014 (capability 100 against 70).  Its rows moved toward the prior mean are 2.5 nats
    below the fit with the rest held; with land's rows and beta re-fitted, within 1.92."""
    from irld_ros.core.estimators.ed import direct_counts, profiled_value
    from irld_ros.core.estimators.latent import make_objective, sufficient_stats
    from irld_ros.core.estimators.nuisance import Nuisance

    sc = calibration_scenario(5007, demos=5, length=15)
    config = variant_config("ed", sc)
    data = sc.simulation.transitions.without_actions()
    est = fit_dynamics(sc.tile_map, config, data)[1]
    mud = sc.tile_map.tile_names.index("mud")
    assert np.asarray(est.extra["boundary_withheld"])[mud, :4].all() and not est.action_identifiable[mud].any()
    assert not (est.action_identifiable & (tv_distance(est.probs, sc.true_probs) > 0.2)).any()
    assert est.action_identifiable.any()  # land's "stay" (pressed, counted) is still claimed
    problem = IRLDProblem.create(sc.tile_map, config).with_transitions_inferred()
    stats = sufficient_stats(sc.tile_map, data)
    objective = make_objective(problem, stats)
    objective.beta = est.beta
    value = lambda t: objective(t, need_grad=False, update_warm_start=False).value  # noqa: E731
    flags = np.zeros(est.action_identifiable.shape, dtype=bool)
    flags[mud, :4] = True
    counts = direct_counts(problem, stats)
    held = boundary_ambiguity(problem, value, est.theta, flags, counts)
    nuisance = Nuisance.of(problem.config)
    tail = np.array([np.log(est.beta)])
    profiled = boundary_ambiguity(
        problem, value, est.theta, flags, counts, profile=lambda t, h: profiled_value(objective, t, h, nuisance, tail)
    )
    assert not held[mud].any() and profiled[mud, :4].all()


def test_pose_only_labels_go_back_to_the_prior_convention_per_tile_type():
    from irld_ros.core.dynamics import logits_from_probs, slip_table
    from irld_ros.core.estimators.ed import canonical_labelling

    sc = calibration_scenario(5000, demos=2, length=4, quick=True)
    problem = IRLDProblem.create(sc.tile_map, EstimatorConfig())
    K = sc.tile_map.n_tile_types
    probs = np.broadcast_to(0.9 * slip_table(0.2) + 0.02, (K, 5, 5)).copy()
    probs /= probs.sum(axis=2, keepdims=True)
    theta = logits_from_probs(probs)
    rotated = theta.copy()
    rotated[0] = theta[0][[3, 0, 1, 2, 4]]  # type 0's labels rotated: "up" now goes left
    rotated[1] = theta[1][[1, 0, 2, 3, 4]]  # type 1's swapped
    np.testing.assert_allclose(canonical_labelling(problem, lambda t: 0.0, rotated), theta)
    # where J says the relabelling costs (an action is observed somewhere), the fit's labels stay
    np.testing.assert_array_equal(canonical_labelling(problem, lambda t: float(np.allclose(t, rotated)), rotated), rotated)


def succession_std(p: float, n: float) -> float:
    """The std of a proportion from n transitions at p with one success and one failure added."""
    q = (n * p + 1) / (n + 2)
    return float(np.sqrt(q * (1 - q) / (n + 1)))


def test_a_pair_is_claimed_no_tighter_than_its_expected_transitions():
    from irld_ros.core.estimators.uncertainty import count_floor

    probs = np.full((1, 5, 5), 0.2)
    probs[0, 0] = [0.5, 0.0, 0.0, 0.0, 0.5]
    std = np.full((1, 5, 5), 0.05)
    factor = count_floor(probs, std, np.array([[20.0, 0.0, 0.5, 100.0, 3.0]]))
    assert factor[0, 0] == pytest.approx((succession_std(0.5, 20) / 0.05) ** 2)  # 0.109 against the Laplace 0.05
    assert factor[0, 1] == factor[0, 2] == 1.0  # no expected transition: the person's choices alone inform it
    assert factor[0, 3] == 1.0  # 100 transitions support 0.040 < 0.05
    assert factor[0, 4] == pytest.approx((succession_std(0.2, 3) / 0.05) ** 2)


def test_the_count_bound_does_not_vanish_at_0_and_1():
    """Calibration test seed 5013, goals-3, 5 demonstrations: land's "down" (intended 0.7)
    taken 7 times was estimated intended 0.94 and claimed at std 0.085, which
    sqrt(p (1 - p) / (n + 1)) allowed; 7 of 7 as intended cannot pin a proportion to 0.1."""
    from irld_ros.core.estimators.uncertainty import count_floor

    probs = np.zeros((1, 5, 5))
    probs[0, :, STAY] = 1.0
    probs[0, 1] = [0.037, 0.939, 0.023, 0.0, 0.001]
    probs[0, 0] = [1.0, 0.0, 0.0, 0.0, 0.0]
    std = np.full((1, 5, 5), 0.01)
    factor = count_floor(probs, std, np.array([[7.0, 7.0, 0.0, 0.0, 0.0]]))
    assert np.sqrt(factor[0, 1]) * 0.01 == pytest.approx(succession_std(0.939, 7)) and succession_std(0.939, 7) > 0.1
    assert np.sqrt(factor[0, 0]) * 0.01 == pytest.approx(np.sqrt(8 / 81 / 8))  # p = 1 from 7: 0.111, not 0
    assert all(succession_std(p, n) >= np.sqrt(p * (1 - p) / (n + 1)) for p in np.linspace(0, 1, 11) for n in (1, 7, 50))
    assert succession_std(0.999, 2000) < 0.001  # many transitions still pin a saturated outcome


def test_pose_only_claims_are_bounded_by_the_expected_count_of_their_actions():
    """Seed 5003, pose-only: land's "down" (truth: down 0.5 / stay 0.5) was estimated as down
    0.44 / left 0.31 at a Laplace std of 0.091 from 21 transitions of the action, and claimed."""
    sc = calibration_scenario(5003, demos=30, length=15)
    est = fit_input(sc.tile_map, variant_config("ed", sc), sc.simulation.transitions, "pose-only", 5003)
    land = sc.tile_map.tile_names.index("land")
    p = est.probs[land, 2, 2]
    assert tv_distance(est.probs, sc.true_probs)[land, 2] > 0.2 and not est.action_identifiable[land, 2]
    assert est.prob_std[land, 2, 2] >= np.sqrt(p * (1 - p) / 30)  # at most about the 21 + 1 of its expected count
    assert est.action_identifiable.any()  # the rest is still claimed where its counts allow


def test_a_transition_two_outcomes_explain_tells_neither_apart():
    from irld_ros.core.estimators.uncertainty import count_floor, told_apart

    bump = np.array([False, True, False, False, True])  # "right" into a wall: right and stay leave the person in the cell
    moved = np.array([False, True, False, False, False])
    clear = told_apart(np.stack([bump, moved]))
    assert clear[0].tolist() == [True, False, True, True, False]  # up, down, left did not happen; right and stay unsplit
    assert clear[1].all()
    probs = np.zeros((1, 5, 5))
    probs[0, :, STAY] = 1.0
    probs[0, STAY] = [0.0, 0.28, 0.0, 0.0, 0.72]  # "stay" claimed to move right, pressed only against the wall
    std = np.full((1, 5, 5), 0.05)
    counts = np.array([[0.0, 0.0, 0.0, 0.0, 101.0]])
    told = np.zeros((1, 5, 5))
    told[0, STAY] = 101.0 * clear[0]
    assert count_floor(probs, std, counts)[0, STAY] == 1.0  # 101 transitions would support 0.044
    assert count_floor(probs, std, counts, apart=told)[0, STAY] == pytest.approx(
        succession_std(0.72, 0) ** 2 / 0.05**2
    )  # none tells stay from right


def test_a_wall_bump_stay_is_not_claimed_from_noisy_poses():
    """Seed 3017 (validation), noise 0.2 told: the person pressed "stay" only at a goal
    against the east wall; "stay" was claimed to move right 0.28 at std 0.098."""
    sc = calibration_scenario(3017, demos=30, length=15)
    est = fit_input(sc.tile_map, variant_config("ed", sc), sc.simulation.transitions, "noise-0.2", 3017)
    land = sc.tile_map.tile_names.index("land")
    assert not est.action_identifiable[land, STAY]
    assert not (est.action_identifiable & (tv_distance(est.probs, sc.true_probs) > 0.2)).any()


def test_pose_only_a_moving_stay_that_a_swap_explains_is_not_claimed():
    """Seed 3012 (validation), pose-only: land's "left" stays half the time; the fit gave that
    to "stay" ("moves left" 0.52 at std 0.04) and left "left" barely used."""
    from irld_ros.core.estimators.ed import moving_stay_swapped

    sc = calibration_scenario(3012, demos=30, length=15)
    est = fit_input(sc.tile_map, variant_config("ed", sc), sc.simulation.transitions, "pose-only", 3012)
    land = sc.tile_map.tile_names.index("land")
    assert not est.action_identifiable[land, STAY]
    assert not (est.action_identifiable & (tv_distance(est.probs, sc.true_probs) > 0.2)).any()
    flags = np.zeros(est.action_identifiable.shape, dtype=bool)
    flags[land, STAY] = True
    same = moving_stay_swapped(est.theta, flags, lambda t: 0.0, 0.1)  # the data cannot tell: withheld
    worse = moving_stay_swapped(est.theta, flags, lambda t: -5.0 if np.any(t != est.theta) else 0.0, 0.1)
    assert same[land, STAY] and not worse.any()


def test_pose_only_claims_that_another_plausible_gamma_overturns_are_withheld():
    """Seed 3018 (validation), pose-only: the person plans at gamma 0.8 against the held 0.9,
    and the fit claimed stairs "right" 0.39 in TV from the truth (std 0.08).  Refitted warm at
    the prior's one-sigma gammas (0.77, 0.96) it moves by 0.55: withheld, while the claims
    that hold at either horizon (land "up", "right"; ice "up") stay."""
    from irld_ros.core.estimators.ed import EDEstimator

    sc = calibration_scenario(3018, demos=30, length=15)
    problem = IRLDProblem.create(sc.tile_map, variant_config("ed", sc))
    data = sc.simulation.transitions.without_actions()
    stairs, land, right = sc.tile_map.tile_names.index("stairs"), sc.tile_map.tile_names.index("land"), 1
    unchecked = EDEstimator(check_held_gamma=False).fit(problem, data)
    est = EDEstimator().fit(problem, data)
    assert unchecked.action_identifiable[stairs, right] and tv_distance(unchecked.probs, sc.true_probs)[stairs, right] > 0.2
    assert est.extra["held_gamma_withheld"][stairs][right] and not est.action_identifiable[stairs, right]
    assert not (est.action_identifiable & (tv_distance(est.probs, sc.true_probs) > 0.2)).any()
    kept = unchecked.action_identifiable & ~np.asarray(est.extra["held_gamma_withheld"], dtype=bool)
    assert kept[land, :2].all() and np.array_equal(est.action_identifiable, kept)


def test_claims_from_noisy_poses_take_the_stricter_std_limit():
    """Test seed 5019 at 0.5 cell widths: land's "right" (right 0.5 / stay 0.5) is estimated at
    right 0.57 / down 0.14 / stay 0.22 (TV 0.28), the stay split with its neighbour "down",
    and under identifiable_std 0.1 alone it is claimed at intended std 0.083; under
    pose_noise_identifiable_std (0.07) no pair of a fit from noisy poses is claimed above it."""
    from irld_ros.core.estimators.uncertainty import rule_std

    sc = calibration_scenario(5019, demos=30, length=15)
    land = sc.tile_map.tile_names.index("land")
    config = variant_config("ed", sc)
    fits = {limit: fit_input(sc.tile_map, config.with_updates(pose_noise_identifiable_std=limit), sc.simulation.transitions, "noise-0.5", 5019) for limit in (1.0, config.pose_noise_identifiable_std)}  # fmt: skip
    loose, strict = fits[1.0], fits[config.pose_noise_identifiable_std]
    assert loose.action_identifiable[land, 2] and tv_distance(loose.probs[land, 2], sc.true_probs[land, 2]) > 0.2
    std = rule_std(np.asarray(loose.prob_std), config.identifiable_outcomes)
    assert config.pose_noise_identifiable_std < std[land, 2] <= config.identifiable_std
    assert not strict.action_identifiable[land, 2]
    flagged = np.asarray(strict.action_identifiable, dtype=bool)
    assert flagged.any() and np.all(
        rule_std(np.asarray(strict.prob_std), config.identifiable_outcomes)[flagged] <= config.pose_noise_identifiable_std
    )
    assert np.array_equal(np.asarray(strict.probs), np.asarray(loose.probs))  # the same fit, a stricter claim
