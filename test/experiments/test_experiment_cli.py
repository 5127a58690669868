"""``irld-ros experiment`` end to end on a small setting: results.json keys and figures."""

from __future__ import annotations

import json
import subprocess
import sys

import yaml

from irld_ros.core.maps.grid_yaml import map_to_dict
from irld_ros.core.maps.thesis import designed_map


def test_experiment_writes_results_and_figures(tmp_path, results_run_keys):
    out = tmp_path / "exp"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "irld_ros",
            "experiment",
            "--map",
            "designed",
            "--demos",
            "20",
            "--seeds",
            "2",
            "--methods",
            "mle,ed",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "mle" in proc.stdout and "ed" in proc.stdout
    results = json.loads((out / "results.json").read_text())
    assert len(results["runs"]) == 4
    run = results["runs"][0]
    for key in results_run_keys:
        assert key in run
    assert set(run["dynamics_error"]) == {"observed", "unobserved"}
    assert set(run["prior_shift"]) == {"observed", "unobserved"}
    assert set(results["summary"]) == {"mle", "ed"}
    assert results["summary"]["ed"]["dynamics_error"]["unobserved"] < results["summary"]["mle"]["dynamics_error"]["unobserved"]
    for name in ("dynamics.png", "values.png", "errors.png"):
        assert (out / name).stat().st_size > 10_000


def test_experiment_takes_a_yaml_map_with_a_third_tile_type(tmp_path):
    data = map_to_dict(designed_map())
    data["tiles"][0] = "MMLLLLL"
    data["legend"]["M"] = "mud"
    data["dynamics"]["mud"] = {"table": [[0.4, 0.1, 0.0, 0.1, 0.4]] * 4 + [[0, 0, 0, 0, 1]]}
    path = tmp_path / "mud.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "mud"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "irld_ros",
            "experiment",
            "--map",
            str(path),
            "--demos",
            "10",
            "--seeds",
            "1",
            "--methods",
            "mle",
            "--out",
            str(out),
            "--quiet",
            "--no-figures",
        ],
        check=True,
        capture_output=True,
    )
    results = json.loads((out / "results.json").read_text())
    assert len(results["runs"][0]["theta_probs"]) == 3
