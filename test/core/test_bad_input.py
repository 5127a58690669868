"""Bad input fails with one clear message naming the offending value."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig, check_field
from irld_ros.core.demos import Transitions, simulate_demos
from irld_ros.core.dynamics import check_slip, true_dynamics
from irld_ros.core.errors import DemonstrationError, IRLDError, ParameterError
from irld_ros.core.estimators import IRLDProblem, SufficientStats, make_estimator
from irld_ros.core.maps.thesis import designed_map


@pytest.fixture
def tile_map():
    return designed_map()


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ({"s": [0, 49], "a": [4, 4], "s_next": [0, 49]}, r"transition 1: state s=49 is out of range; the map has 49 states \(0..48\)"),
        ({"s": [0], "a": [4], "s_next": [-1]}, r"transition 0: state s_next=-1 is out of range"),
        ({"s": [0], "a": [7], "s_next": [0]}, r"transition 0: action 7 is not one of 0..4"),
        ({"s": [0, 0], "a": [1, 1], "s_next": [1, 24]}, r"transition 1: \(0, 0\) -> \(3, 3\) is impossible"),
        ({"s": [0], "a": [4], "s_next": [0], "weight": [-2.0]}, r"transition 0: weight \(count\) -2.0 must be finite and >= 0"),
        ({"s": [0], "a": [4], "s_next": [0], "weight": [np.nan]}, r"transition 0: weight \(count\) nan must be finite"),
    ],
)
def test_inconsistent_demonstrations(tile_map, rows, message):
    rows = {"episode": [0] * len(rows["s"])} | rows
    with pytest.raises(DemonstrationError, match=message):
        SufficientStats.from_transitions(tile_map, Transitions(**rows))


def test_mismatched_transition_arrays():
    with pytest.raises(DemonstrationError, match="transition arrays differ in length: s has 2, a has 1"):
        Transitions(s=[0, 1], a=[0], s_next=[0, 1], episode=[0, 0])


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("beta", 0.0, r"beta must be > 0, got 0.0"),
        ("beta", -3, r"beta must be > 0, got -3"),
        ("gamma", 1.0, r"gamma must be < 1, got 1.0"),
        ("gamma", 0.0, r"gamma must be > 0, got 0.0"),
        ("gamma", float("nan"), r"gamma must be finite, got nan"),
        ("prior_strength", -1.0, r"prior_strength must be >= 0, got -1.0"),
        ("prior_slip", 1.2, r"prior_slip must be <= 1, got 1.2"),
        ("backup", "max", r"backup must be one of boltzmann, lse, mellowmax, got 'max'"),
        ("method", "magic", r"method must be one of mle, ed, serd, neural, got 'magic'"),
        ("max_iter", 2.5, r"max_iter must be an integer, got 2.5"),
        ("beta", "high", r"beta must be a number, got 'high'"),
    ],
)
def test_invalid_parameters(field, value, message):
    with pytest.raises(ParameterError, match=message):
        check_field(field, value)
    with pytest.raises(ParameterError, match=message):
        EstimatorConfig(**{field: value}).validate()


@pytest.mark.parametrize("slip", [-0.1, 1.5, float("nan"), "0.2"])
def test_invalid_slip(slip):
    with pytest.raises(ParameterError, match="slip must be a probability in"):
        check_slip(slip)


def test_invalid_simulation_sizes(tile_map):
    probs = true_dynamics(tile_map)
    with pytest.raises(ParameterError, match="number of demonstrations must be an integer >= 1, got 0"):
        simulate_demos(tile_map, probs, beta=5, gamma=0.9, n_demos=0, length=5, rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="demonstration length must be an integer >= 1, got -2"):
        simulate_demos(tile_map, probs, beta=5, gamma=0.9, n_demos=3, length=-2, rng=np.random.default_rng(0))


def test_estimators_reject_bad_demonstrations_before_any_numerics(tile_map):
    problem = IRLDProblem.create(tile_map, EstimatorConfig())
    bad = Transitions(s=[0], a=[1], s_next=[30], episode=[0])
    for method in ("mle", "ed", "serd"):
        with pytest.raises(IRLDError, match="is impossible"):
            make_estimator(method).fit(problem, bad)


def test_cli_reports_one_sentence_not_a_traceback(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--map", "designed", "--beta", "-1", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == "irld-ros experiment: error: argument --beta: beta must be > 0, got -1.0."
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "x" / "results.json").exists()
    bad_map = tmp_path / "bad.yaml"
    bad_map.write_text("tiles: [LLL, LL]\nlegend: {L: land}\nrewards: [[0,0,1],[0,0]]\n")
    out = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--map", str(bad_map), "--seeds", "1"], capture_output=True, text=True, check=False
    )
    assert out.returncode == 2 and "ragged rows: row 1 'LL' has 2 cells, row 0 has 3" in out.stderr
