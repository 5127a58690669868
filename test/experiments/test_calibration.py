"""irld-ros calibrate: a generated family of people, flags and intervals scored per (tile type, action)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from irld_ros import cli
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.errors import ParameterError
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.metrics import tv_distance
from irld_ros.experiments.calibration import (
    CLASSES,
    TEST_FIRST_SEED,
    VALIDATION_FIRST_SEED,
    CalibrationSettings,
    calibration_scenario,
    flags_at,
    pair_classes,
    rejected_tile_types,
    study_seed,
    summarize,
)
from irld_ros.experiments.provenance import source_digest

QUICK_INPUTS = ("exact", "noise-0.2", "rate-10", "goals-3", "goals-3-candidates")
"""One input class of each way the study delivers data (cells, noisy poses, a bag at a rate,
goal episodes known or hidden); the other classes of INPUTS differ from these in the numbers
and the action flag fit_input passes on (test_tracker_trust fits pose-only and noise-0.4 alike)."""


def test_the_quick_run_writes_results_and_a_reliability_diagram(tmp_path, capsys):
    out = tmp_path / "cal"
    argv = ["calibrate", "--quick", "--variants", "ed,ed-thesis", "--inputs", ",".join(QUICK_INPUTS), "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert (out / "reliability.png").stat().st_size > 0
    assert results["splits"]["validation"]["seeds"] == [VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + 1]
    assert results["splits"]["test"]["seeds"] == [TEST_FIRST_SEED, TEST_FIRST_SEED + 1]
    fits = ["ed", "ed-thesis"] + [f"ed:{name}" for name in QUICK_INPUTS[1:]]
    for split in ("validation", "test"):
        assert set(fits) <= set(results["splits"][split]["summary"])
        for variant in fits:
            s = results["splits"][split]["summary"][variant]
            assert 0.0 <= s["false_identifiable_rate"] <= s["identified_share"] <= 1.0
            assert set(s["classes"]) == set(CLASSES)
            assert sum(c["pairs"] for c in s["classes"].values()) == s["pairs"]
    assert set(results["std_limit"]) == {"ed", "ed-thesis"}
    assert results["code"]["source_sha256"] == source_digest()  # the code that made it
    table = capsys.readouterr().out
    assert "false" in table and "cov90" in table and "identifiable_std chosen on validation" in table


def test_scenarios_are_fixed_by_their_seed_and_cover_the_family():
    a = calibration_scenario(VALIDATION_FIRST_SEED, demos=5, length=10, quick=True)
    b = calibration_scenario(VALIDATION_FIRST_SEED, demos=5, length=10, quick=True)
    np.testing.assert_array_equal(a.simulation.transitions.s, b.simulation.transitions.s)
    seen_betas, seen_wrap, seen_types = set(), set(), set()
    for seed in range(VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + 12):
        sc = calibration_scenario(seed, demos=3, length=8, quick=True)
        seen_betas.add(sc.beta)
        seen_wrap.add(sc.tile_map.wrap)
        seen_types |= set(sc.tile_map.tile_names)
        assert 3 <= sc.tile_map.n_tile_types <= 4
        stuck = [sc.tile_map.tile_names.index(n) for n in rejected_tile_types(sc.tile_map, sc.true_probs)]
        assert set(rejected_tile_types(sc.tile_map, sc.true_probs)) <= {"pit"} and "pit" in sc.tile_map.avoid
        assert not np.isin(sc.tile_map.tile_of_state[sc.simulation.transitions.s_next], stuck).any()  # the pits only
    assert len(seen_betas) >= 3 and seen_wrap == {True, False} and {"mud", "stairs"} <= seen_types


def test_pairs_are_classed_by_what_the_data_show():
    sc = calibration_scenario(VALIDATION_FIRST_SEED + 1, demos=4, length=10, quick=True)
    classes = pair_classes(sc)
    data, tiles = sc.simulation.transitions, sc.tile_map.tile_of_state
    for k, name in enumerate(sc.tile_map.tile_names):
        for a in range(5):
            taken = np.any((tiles[data.s] == k) & (data.a == a))
            entered = np.any(tiles[data.s] == k)
            expected = "taken" if taken else "untaken" if entered else "avoided" if name in sc.tile_map.avoid else "unneeded"
            assert CLASSES[classes[k, a]] == expected


def test_a_tighter_std_limit_never_flags_more_pairs():
    fit = {
        "share": [[0.9, 0.9, -1.0, 0.2, 0.9]],
        "max_std": [[0.3] * 5],
        "intended_std": [[0.01, 0.2, 0.01, 0.01, 0.5]],
        "ambiguity_gap": [[0.0] * 5],
    }
    assert flags_at(fit, 1.0).tolist() == [[True, True, False, False, True]]
    assert flags_at(fit, 0.1).tolist() == [[True, False, False, False, False]]
    assert flags_at(fit | {"ambiguity_gap": [[0.25, 0, 0, 0, 0]]}, 0.1).tolist() == [[False] * 5]  # another optimum 0.25 away
    run = {
        "person_beta": 2.0,
        "mle_tv": [[0.0] * 5],
        "fits": {
            "ed": fit
            | {
                "tv": [[0.5, 0.0, 0.0, 0.0, 0.0]],
                "classes": [[0, 0, 1, 2, 3]],
                "beta": 2.0,
                "wall_time_s": 0.1,
                "inside": {str(q): [[[True] * 5] * 5] for q in (0.5, 0.68, 0.8, 0.9, 0.95, 0.99)},
            }
        },
    }
    run["fits"]["ed"]["identifiable"] = flags_at(fit, EstimatorConfig().identifiable_std).tolist()
    loose, tight = summarize([run], "ed", 1.0), summarize([run], "ed", 0.1)
    assert loose["identified_share"] == pytest.approx(0.6) and tight["identified_share"] == pytest.approx(0.2)
    assert loose["false_identifiable_rate"] == pytest.approx(0.2) == tight["false_identifiable_rate"]


def test_bad_settings_are_one_sentence():
    with pytest.raises(ParameterError, match="give at least one validation or test seed"):
        CalibrationSettings(validation_seeds=0, test_seeds=0).validate()
    with pytest.raises(ParameterError, match="variant must be one of"):
        CalibrationSettings(variants=("nope",)).validate()
    assert cli.main(["calibrate", "--variants", "nope"]) == 2


def test_pooling_keeps_an_untaken_action_from_an_extreme_the_action_likelihood_alone_picks():
    """Validation seed 3010: the person enters stairs but never presses down there; without
    pooling ED sets stairs-down far from the truth, with pooling it borrows from the other moves."""
    scenario = calibration_scenario(VALIDATION_FIRST_SEED + 10, demos=30, length=15)
    k = scenario.tile_map.tile_names.index("stairs")
    assert CLASSES[pair_classes(scenario)[k, 2]] == "untaken"
    errors = {}
    pooled = EstimatorConfig().pooling_strength
    for strength in (0.0, pooled):
        problem = IRLDProblem.create(scenario.tile_map, EstimatorConfig(estimate_beta=True, pooling_strength=strength))
        est = make_estimator("ed").fit(problem, scenario.simulation.transitions)
        errors[strength] = float(tv_distance(est.probs[k, 2], scenario.true_probs[k, 2]))
    assert errors[0.0] > 0.5
    assert errors[pooled] < errors[0.0] / 2


def test_the_harness_scores_the_flags_the_estimator_published():
    """One rule: re-flagging a fit at its own identifiable_std, the ambiguity clause included, gives its published flags.
    On these 6-demonstration seeds the clause decides pairs (seed 5018): without it the re-derived flags would differ."""
    settings = CalibrationSettings(demos=6, validation_seeds=0, test_seeds=20, variants=("ed",)).validate()
    c = EstimatorConfig()
    without_clause = 0
    for seed in settings.splits()["test"][-5:]:
        fit = study_seed(settings, seed)["fits"]["ed"]
        published = np.asarray(fit["identifiable"], dtype=bool)
        np.testing.assert_array_equal(flags_at(fit, c.identifiable_std), published)
        without_clause += int(
            (flags_at(fit | {"ambiguity_gap": np.zeros_like(published, dtype=float)}, c.identifiable_std) != published).sum()
        )
    assert without_clause > 0, "no pair here needs the ambiguity clause: the test would not see it missing"
