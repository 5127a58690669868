"""``irld-ros population`` and the calibration harness's population mode (``irld-ros population-study``)."""

from __future__ import annotations

import json

import numpy as np
import yaml

from irld_ros import cli
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.dynamics import slip_table, stuck_table
from irld_ros.core.gridworld import ACTIONS
from irld_ros.node.persistence.snapshot import snapshot_digest


def snapshot(probs: np.ndarray, identified: np.ndarray, config: dict | None = None) -> dict:
    """A node's estimate.json (the fields ``irld-ros population`` reads), with its checksum."""
    d = {
        "version": 2,
        "config": EstimatorConfig().to_dict() | (config or {}),
        "tile_names": ["land", "pit"],
        "probs": probs.tolist(),
        "prob_std": np.full(probs.shape, 0.02).tolist(),
        "action_identifiable": identified.tolist(),
    }
    return d | {"sha256": snapshot_digest(d)}


def result(probs: np.ndarray, identified: np.ndarray) -> dict:
    """An ``irld-ros estimate`` result JSON (the fields ``irld-ros population`` reads)."""
    names = ["land", "pit"]
    est = {
        "tile_names": names,
        "theta_probs": probs.tolist(),
        "prob_std": np.full(probs.shape, -1.0).tolist(),
        "action_identifiable": {n: {a: bool(v) for a, v in zip(ACTIONS, row)} for n, row in zip(names, identified)},
    }
    return {"config": EstimatorConfig().to_dict(), "estimate": est}


def test_population_reads_state_dirs_snapshots_and_results_and_counts_identified_pairs(tmp_path, capsys):
    inputs = []
    for i, slip in enumerate((0.15, 0.2, 0.25, 0.2)):
        probs = np.stack([slip_table(slip), stuck_table()])
        identified = np.ones((2, 5), dtype=bool)
        identified[1] = i != 0  # one person's pit was not identified
        if i == 0:
            state = tmp_path / "person0"
            state.mkdir()
            (state / "estimate.json").write_text(json.dumps(snapshot(probs, identified)))
            inputs.append(state)
        elif i == 1:
            inputs.append(tmp_path / "person1.json")
            inputs[-1].write_text(json.dumps(snapshot(probs, identified)))
        else:
            inputs.append(tmp_path / f"person{i}.json")
            inputs[-1].write_text(json.dumps(result(probs, identified)))
    out = tmp_path / "population.yaml"
    assert cli.main(["population", *map(str, inputs), "--out", str(out)]) == 0
    model = yaml.safe_load(out.read_text())
    assert model["people"] == 4
    assert model["tile_types"]["land"]["up"]["people"] == 4 and model["tile_types"]["pit"]["up"]["people"] == 3
    mean = model["tile_types"]["land"]["up"]["components"][0]["mean"]
    assert abs(mean[0] - 0.8) < 0.01
    assert "wrote" in capsys.readouterr().out


def test_population_refuses_an_estimate_fitted_with_a_population_prior_and_a_damaged_snapshot(tmp_path, capsys):
    probs = np.stack([slip_table(0.2), stuck_table()])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(snapshot(probs, np.ones((2, 5), dtype=bool), {"population_prior": "/site/population.yaml"})))
    assert cli.main(["population", str(bad), "--out", str(tmp_path / "p.yaml")]) == 2
    assert "population prior" in capsys.readouterr().err
    d = snapshot(probs, np.ones((2, 5), dtype=bool))
    d["probs"][0][0][0] = 0.5
    bad.write_text(json.dumps(d))
    assert cli.main(["population", str(bad), "--out", str(tmp_path / "p.yaml")]) == 2
    assert "checksum" in capsys.readouterr().err


def test_the_quick_population_study_writes_both_priors_at_every_episode_count(tmp_path, capsys):
    out = tmp_path / "population"
    assert cli.main(["population-study", "--quick", "--workers", "0", "--out", str(out), "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    (site,) = results["sites"]
    assert site["site"] == "designed" and site["population"]["people"] == 6
    for person in site["people"]:
        assert [r["episodes"] for r in person["rows"]] == [2, 6]
        for row in person["rows"]:
            assert set(row) == {"episodes", "flat", "population", "population@0.9"}
    for entry in site["summary"]["atypical"]:
        assert entry["population"]["false_rate"] <= entry["flat"]["false_rate"]
    assert "designed" in capsys.readouterr().out


def test_a_population_from_bags_becomes_the_prior_of_irld_ros_estimate(tmp_path, capsys):
    from pathlib import Path

    bag = Path(__file__).resolve().parents[2] / "bags" / "designed.mcap"
    copies = []
    for i in range(3):
        copies.append(tmp_path / f"person{i}.mcap")
        copies[-1].write_bytes(bag.read_bytes())
    model = tmp_path / "population.yaml"
    assert cli.main(["population", *map(str, copies), "--workers", "0", "--out", str(model)]) == 0
    rows = yaml.safe_load(model.read_text())["tile_types"]
    assert rows["land"]["up"]["people"] == 3
    out = tmp_path / "result.json"
    assert cli.main(["estimate", str(bag), "--population-prior", str(model), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["config"]["population_prior"] == str(model.absolute())
    assert cli.main(["population", str(out), "--out", str(tmp_path / "again.yaml")]) == 2
    assert "population prior" in capsys.readouterr().err
