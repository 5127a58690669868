"""The population model and the robust population prior (irld_ros.core.population)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import slip_table, stuck_table, true_dynamics
from irld_ros.core.errors import ParameterError
from irld_ros.core.fit import fit_dynamics
from irld_ros.core.gridworld import ACTIONS
from irld_ros.core.maps.thesis import designed_map, unreachable_map
from irld_ros.core.population import (
    CONCENTRATION_MAX,
    Component,
    PersonSummary,
    PopulationModel,
    PopulationRow,
    fit_population,
    load_population,
    save_population,
)
from irld_ros.node.capability import tile_capability


def people_from(rows: np.ndarray, name: str = "stairs") -> list[PersonSummary]:
    """One summary per row of ``rows`` (N, 5): every action of tile type ``name`` has that row."""
    return [
        PersonSummary((name,), np.broadcast_to(r, (1, 5, 5)).copy(), np.full((1, 5, 5), 0.01), np.ones((1, 5), dtype=bool)) for r in rows
    ]


def test_the_concentration_follows_the_spread_of_the_people():
    rng = np.random.default_rng(0)
    mean = np.array([0.6, 0.15, 0.05, 0.15, 0.05])
    tight = fit_population(people_from(rng.dirichlet(60 * mean, 40))).rows["stairs"]["up"].components
    loose = fit_population(people_from(rng.dirichlet(8 * mean, 40))).rows["stairs"]["up"].components
    assert len(tight) == 1 and len(loose) == 1
    assert tight[0].concentration > 2 * loose[0].concentration
    assert 3 < loose[0].concentration < 20
    np.testing.assert_allclose(tight[0].mean, mean, atol=0.03)


def test_bic_splits_people_who_can_use_a_type_from_those_who_cannot():
    rng = np.random.default_rng(1)
    walk = rng.dirichlet(50 * slip_table(0.3)[0] + 0.2, 12)
    stuck = rng.dirichlet(50 * stuck_table()[0] + 0.2, 6)
    comps = fit_population(people_from(np.concatenate([walk, stuck]))).rows["stairs"]["up"].components
    assert len(comps) == 2
    weights = sorted(c.weight for c in comps)
    np.testing.assert_allclose(weights, [6 / 18, 12 / 18], atol=0.02)


def test_a_pair_identified_by_too_few_people_is_left_out():
    people = people_from(np.tile(slip_table(0.2)[0], (5, 1)))
    for p in people[2:]:
        p.identified[0, 1] = False
    model = fit_population(people)
    assert "up" in model.rows["stairs"] and "right" not in model.rows["stairs"]
    assert model.rows["stairs"]["up"].components[0].concentration == CONCENTRATION_MAX  # people who agree exactly


def test_the_model_file_round_trips_and_holds_no_per_person_data(tmp_path):
    rng = np.random.default_rng(2)
    rows = rng.dirichlet(30 * slip_table(0.2)[0] + 0.1, 9)
    model = fit_population(people_from(rows))
    path = save_population(model, tmp_path / "population.yaml")
    back = load_population(path)
    assert back.people == 9 and back.rows["stairs"]["up"].people == 9
    np.testing.assert_allclose(back.rows["stairs"]["up"].components[0].mean, model.rows["stairs"]["up"].components[0].mean)
    d = yaml.safe_load(path.read_text())
    assert set(d) == {"format", "people", "outcomes", "tile_types"}
    for actions in d["tile_types"].values():
        for row in actions.values():
            assert set(row) == {"people", "components"}
            for c in row["components"]:
                assert set(c) == {"weight", "mean", "concentration"}
                assert not any(np.allclose(c["mean"], r, atol=1e-6) for r in rows)


def test_a_damaged_model_is_one_sentence(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "format: irld-population-1\npeople: 2\ntile_types: {land: {up: {people: 3, components: [{weight: 2, mean: [1], concentration: 1}]}}}\n"
    )
    with pytest.raises(ParameterError, match="land/up"):
        load_population(bad)
    with pytest.raises(ParameterError, match="cannot read"):
        load_population(tmp_path / "missing.yaml")


def strong(name_rows: dict[str, np.ndarray]) -> PopulationModel:
    """A population of 50 people who all have these action x outcome tables."""
    rows = {
        name: {a: PopulationRow(50, (Component(1.0, (table[i] + 1e-3) / (1 + 5e-3), CONCENTRATION_MAX),)) for i, a in enumerate(ACTIONS)}
        for name, table in name_rows.items()
    }
    return PopulationModel(50, rows)


def demos(tile_map, probs, n: int, seed: int = 0, reject=("pit",)):
    return simulate_demos(
        tile_map, probs, beta=5.0, gamma=0.9, n_demos=n, length=15, rng=np.random.default_rng(seed), reject_tile_types=reject
    ).transitions


def test_a_tile_type_the_data_never_touch_stays_exactly_as_with_the_flat_prior():
    tile_map = unreachable_map()
    data = demos(tile_map, true_dynamics(tile_map), 8)
    model = strong({"pit": stuck_table(), "land": slip_table(0.2)})
    _, flat = fit_dynamics(tile_map, EstimatorConfig(), data)
    _, pop = fit_dynamics(tile_map, EstimatorConfig(), data, population=model)
    pit = tile_map.tile_names.index("pit")
    assert not np.any(pop.action_identifiable[pit]) and tile_capability(pop, 2)[pit] == -1
    np.testing.assert_array_equal(pop.probs[pit], flat.probs[pit])
    np.testing.assert_array_equal(pop.prob_std[pit], flat.prob_std[pit])
    assert not np.any(np.asarray(pop.extra["population"]["taken"])[pit])


def test_a_typical_person_is_identified_sooner_and_an_atypical_one_is_not_pulled_to_the_crowd():
    tile_map = designed_map()
    model = strong({"pit": stuck_table(), "land": slip_table(0.2)})
    typical = demos(tile_map, true_dynamics(tile_map), 3, seed=4)
    _, flat = fit_dynamics(tile_map, EstimatorConfig(), typical)
    _, pop = fit_dynamics(tile_map, EstimatorConfig(), typical, population=model)
    assert not flat.identifiable[0] and pop.identifiable[0]  # land, taken: its outcomes agree with the crowd's
    assert abs(tile_capability(pop, 2)[0] - 20) <= 5
    # the pit, never entered, keeps the flat fit: the population never speaks for a row the person never tried
    np.testing.assert_array_equal(pop.probs[1], flat.probs[1])
    np.testing.assert_array_equal(pop.action_identifiable[1], flat.action_identifiable[1])
    crosser = np.stack([slip_table(0.2), slip_table(0.2)])  # can cross the pit most people cannot
    data = demos(tile_map, crosser, 6, seed=5, reject=())
    _, flat = fit_dynamics(tile_map, EstimatorConfig(), data)
    _, pop = fit_dynamics(tile_map, EstimatorConfig(), data, population=model)
    assert not np.any(np.asarray(pop.extra["population"]["taken"])[1])
    bayes = np.asarray(pop.extra["population"]["bayes_factor"])[1, :4]  # -1: not computed (flat identified, or never taken)
    assert (bayes >= 0).any() and np.all(bayes[bayes >= 0] < 1e-3)  # the person's own outcomes speak against the crowd
    np.testing.assert_array_equal(pop.action_identifiable[1], flat.action_identifiable[1])
    np.testing.assert_array_equal(pop.probs[1], flat.probs[1])


def test_the_population_prior_from_the_config_and_a_warm_start_from_its_flat_fit(tmp_path):
    tile_map = designed_map()
    path = save_population(strong({"pit": stuck_table(), "land": slip_table(0.2)}), tmp_path / "population.yaml")
    data = demos(tile_map, true_dynamics(tile_map), 3, seed=4)
    config = EstimatorConfig(population_prior=str(path))
    _, pop = fit_dynamics(tile_map, config, data)
    assert pop.identifiable[0]
    _, again = fit_dynamics(tile_map, config, data, warm_start=pop)
    np.testing.assert_allclose(again.probs, pop.probs, atol=0.02)
    with pytest.raises(ParameterError, match="method ed"):
        fit_dynamics(tile_map, config.with_updates(method="mle"), data)
