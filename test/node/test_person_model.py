"""node/person_model.py: an estimate as the fields of irld_msgs/PersonModel, the .msg file they fill."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.interfaces import person_model_layout
from irld_ros.node.person_model import FIELDS, person_model_fields, probs_of_fields

ROOT = Path(__file__).resolve().parents[2]


def msg_fields() -> list[tuple[str, str]]:
    """(type, name) of each field of irld_msgs/msg/PersonModel.msg, in order."""
    lines = (ROOT / "irld_msgs" / "msg" / "PersonModel.msg").read_text().splitlines()
    return [tuple(m.groups()) for line in lines if (m := re.match(r"^(\S+)\s+(\w+)", line.split("#")[0].strip()))]


def test_the_fields_are_the_message_definition_after_its_header():
    fields = msg_fields()
    assert fields[0] == ("std_msgs/Header", "header")
    assert [name for _, name in fields[1:]] == list(FIELDS)
    arrays = {name for kind, name in fields if kind.endswith("[]")}
    assert arrays == {name for name, _, _ in person_model_layout(("land", "pit"))}


def test_an_estimate_becomes_flat_row_major_fields(designed):
    tile_map, _, data = designed
    est = make_estimator("mle").fit(IRLDProblem.create(tile_map, EstimatorConfig(method="mle")), data)
    fields = person_model_fields(
        est, tile_names=tile_map.tile_names, sequence=749, status="ok", gamma=0.9, backup="lse", n_transitions=750, n_episodes=50
    )
    assert list(fields) == list(FIELDS)
    probs, std = probs_of_fields(fields)
    assert np.array_equal(probs, est.probs) and np.array_equal(std, est.prob_std, equal_nan=True)
    k, a, o = 1, 2, 3
    assert fields["probs"][(k * 5 + a) * 5 + o] == est.probs[k, a, o]
    assert fields["action_identifiable"][k * 5 + a] == bool(est.action_identifiable[k, a])
    assert fields["identifiable"] == est.identifiable.tolist() and fields["method"] == "mle"
    again = json.loads(json.dumps(fields))  # JSON-ready, as irld-ros estimate --out writes it (NaN as NaN)
    assert json.dumps(again, sort_keys=True) == json.dumps(fields, sort_keys=True)


def test_before_an_estimate_the_fields_say_there_is_none():
    fields = person_model_fields(
        None,
        tile_names=("land", "pit"),
        sequence=5,
        status="no update yet",
        gamma=0.9,
        backup="lse",
        n_transitions=3,
        n_episodes=1,
        method="ed",
    )
    assert fields["sequence"] == -1 and fields["method"] == "ed" and not fields["converged"]
    assert len(fields["probs"]) == 50 and all(math.isnan(v) for v in fields["probs"])
    assert fields["action_identifiable"] == [False] * 10 and fields["identifiable"] == [False, False]
