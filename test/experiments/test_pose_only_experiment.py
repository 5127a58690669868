"""``irld-ros experiment --pose-only``: the thesis's maps fitted from the cells alone."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from irld_ros.core.demos import UNOBSERVED_ACTION
from irld_ros.core.errors import ParameterError
from irld_ros.experiments.tabular import ExperimentSettings, run_seed


def test_a_pose_only_seed_fits_the_cells_without_their_actions(monkeypatch):
    from irld_ros.core.estimators.ed import EDEstimator

    seen = []
    fit = EDEstimator.fit

    def spy(self, problem, data, warm_start=None):
        seen.append(np.asarray(data.a).copy())
        return fit(self, problem, data, warm_start)

    monkeypatch.setattr(EDEstimator, "fit", spy)
    settings = ExperimentSettings(map="designed", demos=6, length=10, seeds=1, methods=("ed",), pose_only=True).validate()
    records, context = run_seed(settings, 0)
    assert seen and all((a == UNOBSERVED_ACTION).all() for a in seen)
    assert (context["transitions"].a != UNOBSERVED_ACTION).all()  # the scoring keeps the simulated actions
    assert records[0]["dynamics_error"]["observed"] is not None
    with pytest.raises(ParameterError, match="only method ed does; got methods ed, mle"):
        ExperimentSettings(map="designed", methods=("ed", "mle"), pose_only=True).validate()


def test_the_cli_runs_a_pose_only_experiment(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--map", "designed", "--demos", "8", "--seeds", "1", "--methods", "ed"]
        + ["--pose-only", "--out", str(out), "--quiet", "--no-figures"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "pose-only" in proc.stdout.splitlines()[0]
    assert json.loads((out / "results.json").read_text())["settings"]["pose_only"] is True
    bad = subprocess.run(
        [sys.executable, "-m", "irld_ros", "experiment", "--pose-only", "--methods", "mle", "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0 and "only method ed does" in bad.stderr and "Traceback" not in bad.stderr
