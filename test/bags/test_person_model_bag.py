"""A PersonModel in a bag: written with its message definition, read back by rosbags field for field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from irld_ros.bags import BagReader, BagWriter
from irld_ros.bags.schema import message_definition, type_hash
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.node.person_model import FIELDS, person_model_fields

STAMP_NS = 1_700_000_123_456_789_000


@pytest.fixture(scope="module")
def fields(designed):
    tile_map, _, data = designed
    est = make_estimator("mle").fit(IRLDProblem.create(tile_map, EstimatorConfig(method="mle")), data)
    return person_model_fields(
        est,
        tile_names=tile_map.tile_names,
        sequence=len(data) - 1,
        status="ok",
        gamma=0.9,
        backup="lse",
        n_transitions=len(data),
        n_episodes=50,
    )


def same(read, wrote) -> bool:
    """A field read back equals the one written (arrays element by element, NaN as NaN)."""
    if isinstance(wrote, list):
        return len(read) == len(wrote) and all(same(r, w) for r, w in zip(list(read), wrote))
    if isinstance(wrote, float) and math.isnan(wrote):
        return math.isnan(read)
    return read == wrote and type(wrote)(read) == wrote


def test_rosbags_reads_every_field_of_a_person_model_we_wrote(tmp_path, fields):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path / "model"
    with BagWriter(path) as bag:
        bag.write_person_model(fields, frame_id="map", stamp_ns=STAMP_NS, log_time_ns=STAMP_NS)
    # rosbags knows no irld_msgs: it builds the type from the definition in the bag's schema alone
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        (conn,) = reader.connections
        assert conn.msgtype == "irld_msgs/msg/PersonModel" and conn.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        (msg,) = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert msg.header.frame_id == "map" and (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(STAMP_NS, 10**9)
    for name in FIELDS:
        assert same(getattr(msg, name), fields[name]), name
    assert np.asarray(msg.probs).reshape(2, 5, 5)[1, 2, 3] == fields["probs"][(1 * 5 + 2) * 5 + 3]


def test_the_schema_is_the_installed_definition_and_its_hash(tmp_path, fields):
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    path = tmp_path / "model.mcap"
    with BagWriter(path) as bag:
        bag.write_person_model(fields, frame_id="map", stamp_ns=STAMP_NS, log_time_ns=STAMP_NS)
    info = BagReader(path).topics["/estimator/person_model"]
    text = message_definition("irld_msgs/msg/PersonModel")
    assert text.startswith("# One consistent estimate") and "MSG: std_msgs/Header" in text
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, "irld_msgs/msg/PersonModel"))
    assert store.hash_rihs01("irld_msgs/msg/PersonModel") == type_hash("irld_msgs/msg/PersonModel")
    assert info.type == "irld_msgs/msg/PersonModel"
    (read,) = [m.msg for m in BagReader(path).messages([info.name], decode=True)]
    assert list(read.tile_types) == fields["tile_types"] and read.n_episodes == 50


def test_the_offline_estimate_writes_the_same_person_model_fields(tmp_path):
    import json

    from irld_ros.bags.estimate import estimate_bag
    from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
    from irld_ros.core.json_file import write_json

    path = tmp_path / "sim.mcap"
    simulate_to_bag(SimulationSettings(seed=4, demos=5), path)
    result = estimate_bag(path, "mle")
    model = json.loads(write_json(tmp_path / "result.json", result).read_text())["person_model"]  # as irld-ros estimate --out writes it
    assert list(model) == list(FIELDS)
    assert model["probs"] == np.asarray(result["estimate"]["theta_probs"]).reshape(-1).tolist()
    assert model["tile_types"] == result["estimate"]["tile_names"] and model["method"] == "mle"
    assert model["n_transitions"] == result["data"]["transitions"] and model["n_episodes"] == result["data"]["episodes"] == 5
    assert model["sequence"] == model["n_transitions"] - 1 and model["status"].startswith("ok: mle on ")
    assert (model["gamma"], model["backup"]) == (result["config"]["gamma"], result["config"]["backup"])
    # and it is a PersonModel a bag can carry
    with BagWriter(tmp_path / "model.mcap") as bag:
        bag.write_person_model(model, frame_id="map", stamp_ns=STAMP_NS, log_time_ns=STAMP_NS)
