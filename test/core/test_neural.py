"""Neural IRLD: the bilevel estimator, the thesis algorithms, networks, the harness.

Small maps and few steps so that the whole file runs in well under two minutes on two
CPU cores.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from irld_ros.cli import main
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import IRLDProblem, SufficientStats, make_estimator
from irld_ros.core.estimators.neural.bilevel import (
    BilevelObjective,
    BilevelSettings,
    NeuralEstimator,
    bilevel_action_gradient,
    build_transition_net,
)
from irld_ros.core.estimators.neural.data import per_state_log_likelihood_np
from irld_ros.core.estimators.neural.nets import DTYPE, TransitionNet, load_networks, resolve_device, save_networks, state_action_features
from irld_ros.core.maps.grid_yaml import parse_map, save_map
from irld_ros.core.maps.thesis import unreachable_map
from irld_ros.core.metrics import prior_shift
from irld_ros.experiments.neural_thesis import (
    THESIS_ALGORITHMS,
    ThesisEstimator,
    algorithm_settings,
    bellman_residual_t,
    bidirectional_kl_t,
    soft_value_t,
)

TINY = {
    "name": "tiny",
    # column 4 is a pit strip; the goal (reward 5) is at row 1, column 0; walls, no wrap
    "tiles": ["LLLLP", "LLLLP", "LLLLP"],
    "legend": {"L": "land", "P": "pit"},
    "goals": [{"cell": [1, 0], "reward": 5.0}],
    "starts": [[0, 2], [2, 2], [1, 2]],
    "wrap": False,
    "dynamics": {"land": {"slip": 0.2}, "pit": "stuck"},
}


@pytest.fixture(scope="module")
def tiny():
    """A 3 x 5 map, its truth and 12 short demonstrations that avoid the pits."""
    tile_map = parse_map(TINY, source="tiny")
    probs = true_dynamics(tile_map)
    sim = simulate_demos(
        tile_map, probs, beta=5.0, gamma=0.9, n_demos=12, length=6, rng=np.random.default_rng(3), reject_tile_types=("pit",)
    )
    return tile_map, probs, sim.transitions


def tiny_problem(tile_map, **changes):
    return IRLDProblem.create(tile_map, EstimatorConfig(uncertainty="none", max_iter=30, **changes))


# ------------------------------------------------------------------ networks


def test_save_load_round_trip_uses_weights_only(tmp_path, tiny):
    tile_map, _, _ = tiny
    problem = tiny_problem(tile_map)
    net = build_transition_net(problem, BilevelSettings(), torch.device("cpu"))
    with torch.no_grad():
        net.W.normal_()
        net.theta_bar.normal_()
    x = torch.as_tensor(state_action_features(tile_map), dtype=DTYPE)
    tile = torch.as_tensor(np.repeat(tile_map.tile_of_state, 5))
    save_networks(tmp_path / "net.pt", {"transition": net.state_dict()}, {"hidden": 32, "architecture": "tile_heads"})
    state_dicts, meta = load_networks(tmp_path / "net.pt")
    fresh = TransitionNet(x.shape[1], 2, hidden=meta["hidden"], architecture=meta["architecture"])
    fresh.load_state_dict(state_dicts["transition"])
    torch.testing.assert_close(fresh(x, tile), net(x, tile), rtol=0.0, atol=1e-12)


class _NotAStateDict:
    pass


def test_load_networks_refuses_pickled_objects(tmp_path):
    torch.save({"format": "irld_ros.neural/1", "state_dicts": {}, "meta": _NotAStateDict()}, tmp_path / "evil.pt")
    with pytest.raises(ParameterError, match="cannot load networks"):
        load_networks(tmp_path / "evil.pt")
    torch.save({"x": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ParameterError, match="not an irld_ros network file"):
        load_networks(tmp_path / "other.pt")


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_cuda_device_without_cuda_is_one_clear_error():
    with pytest.raises(ParameterError, match="device 'cuda'"):
        resolve_device("cuda")


# ------------------------------------------------------------------ bilevel


def objective_value(objective: BilevelObjective) -> float:
    """J (incl. the residual penalty) recomputed from scratch by a cold VI."""
    with torch.no_grad():
        P = objective.state_probs().numpy()
        penalty = objective.residual_weight * float(objective.net.residual_penalty())
    l_pi, _, _, _ = bilevel_action_gradient(objective.problem, P, objective.stats)
    l_T, _ = per_state_log_likelihood_np(P, objective.groups)
    prior = float(np.sum(objective.prior_w[:, None, None] * objective.problem.prior.mean[objective.problem.tile] * np.log(P)))
    return l_pi + l_T + prior - penalty


def test_bilevel_gradient_matches_finite_differences(tiny):
    """Autograd through P.backward(dL_pi/dP) (adjoint) equals central differences of J."""
    tile_map, _, data = tiny
    problem = tiny_problem(tile_map, vi_tol=1e-13)
    net = build_transition_net(problem, BilevelSettings(hidden=8), torch.device("cpu"))
    torch.manual_seed(1)
    with torch.no_grad():
        net.theta_bar.normal_(0.0, 0.5)
        net.W.normal_(0.0, 0.3)
    objective = BilevelObjective(problem, data, net, torch.device("cpu"))
    objective.residual_weight = 0.1
    net.zero_grad()
    objective.loss_and_backward()
    params = dict(net.named_parameters())
    rng = np.random.default_rng(0)
    checked = 0
    for name in ("theta_bar", "W", "body.0.parametrizations.weight.original1"):
        p = params[name]
        grad = -p.grad.detach().clone() / objective.scale  # loss = -J * scale
        for _ in range(3):
            idx = tuple(int(rng.integers(n)) for n in p.shape)
            h = 1e-5
            with torch.no_grad():
                p[idx] += h
                up = objective_value(objective)
                p[idx] -= 2 * h
                down = objective_value(objective)
                p[idx] += h
            fd = (up - down) / (2 * h)
            assert grad[idx].item() == pytest.approx(fd, rel=1e-4, abs=1e-6), (name, idx)
            checked += 1
    assert checked == 9


def test_bilevel_is_reproducible_with_a_seed(tiny):
    tile_map, _, data = tiny
    settings = BilevelSettings(max_steps=15, joint_steps=10)
    a = NeuralEstimator(settings).fit(tiny_problem(tile_map, seed=4), data)
    b = NeuralEstimator(settings).fit(tiny_problem(tile_map, seed=4), data)
    c = NeuralEstimator(settings).fit(tiny_problem(tile_map, seed=5), data)
    assert np.array_equal(a.extra["state_probs"], b.extra["state_probs"])
    assert all(torch.equal(a.extra["state_dict"][k], b.extra["state_dict"][k]) for k in a.extra["state_dict"])
    assert not all(torch.equal(a.extra["state_dict"][k], c.extra["state_dict"][k]) for k in a.extra["state_dict"])
    np.testing.assert_allclose(a.probs.sum(axis=-1), 1.0)


def test_make_estimator_neural_fits_and_warm_starts(tiny):
    tile_map, _, data = tiny
    problem = tiny_problem(tile_map, method="neural")
    estimator = make_estimator("neural")
    assert isinstance(estimator, NeuralEstimator) and estimator.name == "neural"
    first = estimator.fit(problem, data)
    assert first.method == "neural" and first.probs.shape == (2, 5, 5)
    assert set(first.log_likelihood) >= {"action", "transition", "prior", "total"}
    assert "warm-started" not in first.message
    second = estimator.fit(problem, data, warm_start=first)
    assert "warm-started" in second.message
    # the warm start begins where the first fit ended: its first evaluation is that J
    assert second.extra["curve"][0] == pytest.approx(first.extra["curve"][-1], rel=1e-6, abs=1e-6)
    assert second.log_likelihood["total"] >= first.log_likelihood["total"] - 1e-6


def test_bilevel_leaves_unreachable_dynamics_at_the_prior():
    tile_map = unreachable_map()
    probs = true_dynamics(tile_map)
    sim = simulate_demos(
        tile_map, probs, beta=5.0, gamma=0.9, n_demos=12, length=15, rng=np.random.default_rng(0), reject_tile_types=("pit",)
    )
    # the share rule alone: 12 demonstrations leave land moves with stds above the default limit
    problem = IRLDProblem.create(tile_map, EstimatorConfig(max_iter=40, identifiable_std=1.0))
    est = NeuralEstimator(BilevelSettings(joint_steps=20)).fit(problem, sim.transitions)
    # Laplace on the tile-level head: land informed by the data, pits not
    assert np.all(np.isfinite(est.prob_std))
    assert list(est.identifiable) == [True, False]
    assert est.information_share[1] < 0.05
    observed = SufficientStats.from_transitions(tile_map, sim.transitions).observed
    assert list(observed) == [True, False]
    assert prior_shift(est.probs, problem.prior.mean, observed)["unobserved"] <= 0.05
    # and the land dynamics did move toward the data
    assert prior_shift(est.probs, problem.prior.mean, observed)["observed"] > 0.01


# ------------------------------------------------------------------ thesis terms and algorithms


def test_bellman_residual_vanishes_at_the_soft_value_iteration_fixed_point(tiny):
    tile_map, probs, _ = tiny
    problem = tiny_problem(tile_map)
    vi = problem.solve(probs)
    P = torch.as_tensor(probs[tile_map.tile_of_state], dtype=DTYPE)
    Q = torch.as_tensor(vi.Q, dtype=DTYPE)
    V = soft_value_t(Q, 5.0, "lse")
    np.testing.assert_allclose(V.numpy(), vi.V, atol=1e-9)
    delta = bellman_residual_t(Q, P, V, torch.as_tensor(problem.R, dtype=DTYPE), torch.as_tensor(problem.succ), 0.9)
    assert float(delta.abs().max()) < 1e-8
    assert (
        float(bellman_residual_t(Q + 1.0, P, V, torch.as_tensor(problem.R, dtype=DTYPE), torch.as_tensor(problem.succ), 0.9).abs().min())
        > 0.5
    )


def test_bidirectional_kl_is_zero_only_for_equal_dynamics():
    P = torch.softmax(torch.randn(4, 5, 5, dtype=DTYPE), dim=-1)
    s, a, n = torch.tensor([0, 1, 3]), torch.tensor([2, 0, 4]), torch.tensor([1.0, 2.0, 1.0], dtype=DTYPE)
    assert float(bidirectional_kl_t(P, P, s, a, n)) == pytest.approx(0.0, abs=1e-12)
    Q = torch.softmax(torch.randn(4, 5, 5, dtype=DTYPE), dim=-1)
    assert float(bidirectional_kl_t(P, Q, s, a, n)) > 0.0
    # only observed (s, a) count (eq. 4.7): changing an unobserved row changes nothing
    Q2 = P.clone()
    Q2[2] = Q[2]
    assert float(bidirectional_kl_t(P, Q2, s, a, n)) == pytest.approx(0.0, abs=1e-12)


EXPECTED_PHASES = {
    "A.0": "A.0",
    "A.1": "A.1",
    "A.2": "A.2",
    "B.0": "[BR_theta]",
    "B.1": "[BR_theta, KL]",
    "B.LQ": "[BR^O_theta, KL]",
    "BR_theta": "[BR_theta]",
}


@pytest.mark.parametrize("algorithm", THESIS_ALGORITHMS)
def test_each_thesis_algorithm_runs_and_returns_an_estimate(tiny, algorithm):
    tile_map, probs, data = tiny
    settings = algorithm_settings(algorithm, steps=12, cycles=2, phase_steps=6, mle_steps=10, bellman_steps=10, log_every=3)
    est = ThesisEstimator(algorithm, settings).fit(tiny_problem(tile_map, method="neural"), data)
    assert est.method == f"neural-{algorithm}"
    assert np.all(np.isfinite(est.probs)) and np.allclose(est.probs.sum(axis=-1), 1.0)
    assert est.Q.shape == (tile_map.n_states, 5) and np.all(np.isfinite(est.Q))
    labels = [label for _, label in est.extra["phases"]]
    assert labels[:2] == ["theta<-MLE [L_T]", "phi<-BR_phi"]
    assert EXPECTED_PHASES[algorithm] in labels
    assert est.extra["curves"] and "losses/L_pi" in est.extra["curves"][-1]


def test_unknown_algorithm_is_one_clear_error():
    with pytest.raises(ParameterError, match="algorithm must be one of"):
        algorithm_settings("C.7")


# ------------------------------------------------------------------ harness and CLI


def test_fault_lines_cli_writes_results_with_the_tabular_keys(tmp_path, tiny, results_run_keys):
    tile_map, _, _ = tiny
    save_map(tile_map, tmp_path / "tiny.yaml")
    out = tmp_path / "out"
    code = main(
        [
            "fault-lines",
            "--map",
            str(tmp_path / "tiny.yaml"),
            "--seeds",
            "1",
            "--thesis-seeds",
            "1",
            "--algorithms",
            "mle,A.0,B.0,bilevel",
            "--rhos",
            "1",
            "--scale",
            "0.02",
            "--demos",
            "8",
            "--length",
            "6",
            "--no-figures",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in results["runs"]] == ["mle", "A.0", "B.0", "bilevel"]
    for run in results["runs"]:
        for key in results_run_keys:
            assert key in run
    assert "curves" in results["runs"][1] and "curves" not in results["runs"][0]
    assert set(results["summary"]) == {"mle", "A.0", "B.0", "bilevel"}
    assert "fig4_3_likelihood_scales" in results["fault_lines"] and "fig4_9_stay_mass" in results["fault_lines"]


def test_fault_lines_rejects_an_unknown_algorithm(tmp_path, capsys):
    assert main(["fault-lines", "--algorithms", "A.0,Z.9", "--out", str(tmp_path)]) == 2
    assert "unknown algorithm 'Z.9'" in capsys.readouterr().err


def test_estimate_networks_file_restores_the_warm_start(tmp_path, tiny):
    from irld_ros.core.estimators.neural.bilevel import load_warm_start_extra, save_estimate_networks

    tile_map, _, data = tiny
    problem = tiny_problem(tile_map, method="neural")
    first = NeuralEstimator(BilevelSettings(joint_steps=5)).fit(problem, data)
    save_estimate_networks(first, tmp_path / "neural.pt")
    extra = load_warm_start_extra(tmp_path / "neural.pt")
    assert extra["net_meta"] == first.extra["net_meta"]
    assert all(torch.equal(extra["state_dict"][k], first.extra["state_dict"][k]) for k in extra["state_dict"])
    first.extra = extra  # as if restored from a JSON snapshot plus this file
    second = NeuralEstimator(BilevelSettings(joint_steps=5)).fit(problem, data, warm_start=first)
    assert "warm-started" in second.message
