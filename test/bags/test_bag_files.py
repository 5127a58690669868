"""Bags: simulate -> bag -> estimate, rosbag2 / rosbags interoperability, bad bags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from irld_ros.bags import BagReader, BagWriter, Qos, parse_qos, playback_qos
from irld_ros.bags.demonstrations import TOPICS, read_demonstrations
from irld_ros.bags.estimate import estimate_bag
from irld_ros.bags.schema import message_definition, type_hash
from irld_ros.bags.simulate import SimulationSettings, simulate_to_bag
from irld_ros.cli import main as cli_main
from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.errors import BagError
from irld_ros.core.estimators import IRLDProblem, make_estimator
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.pairing import PairingSettings

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "rosbag2"
S = 1_000_000_000


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory):
    """A designed-map bag (30 episodes, seed 3) and its simulation report."""
    path = tmp_path_factory.mktemp("bags") / "designed.mcap"
    report = simulate_to_bag(SimulationSettings(map="designed", seed=3, demos=30), path)
    return path, report


def _same(a, b):
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("s", "a", "s_next", "episode"))


# ---------------------------------------------------------------- round trip


def test_bag_transitions_equal_the_in_memory_simulation(sim_bag):
    path, report = sim_bag
    tile_map = designed_map()
    sim = simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=5.0,
        gamma=0.9,
        n_demos=30,
        length=15,
        rng=np.random.default_rng(10_003),
        reject_tile_types=("pit",),
    )
    demos = read_demonstrations(path)
    assert len(demos.transitions) == 30 * 15
    assert _same(demos.transitions, sim.transitions)
    assert demos.stats.episodes == 30 and demos.stats.paired == 30 * 16
    np.testing.assert_array_equal(demos.tile_map.tiles, tile_map.tiles)
    np.testing.assert_array_equal(demos.tile_map.rewards, tile_map.rewards)
    np.testing.assert_allclose(demos.truth.true_probs, true_dynamics(tile_map))
    assert demos.geometry == GridGeometry(7, 7)


@pytest.mark.parametrize("method", ["mle", "ed"])
def test_estimate_from_bag_equals_in_memory_estimate(sim_bag, method):
    path, report = sim_bag
    result = estimate_bag(path, method, uncertainty="none", max_iter=40)
    config = EstimatorConfig(method=method, uncertainty="none", max_iter=40)
    expected = make_estimator(method).fit(IRLDProblem.create(designed_map(), config), report.simulation.transitions)
    np.testing.assert_array_equal(np.array(result["estimate"]["theta"]), expected.theta)
    assert result["estimate"]["log_likelihood"] == pytest.approx(expected.log_likelihood)
    assert result["metrics"]["dynamics_error"]["observed"] is not None
    assert result["config"]["beta"] == 5.0 and result["data"]["transitions"] == 450


def test_dropped_messages_never_join_non_consecutive_samples(tmp_path):
    path = tmp_path / "dropped.mcap"
    report = simulate_to_bag(SimulationSettings(seed=1, demos=20, drop_rate=0.2), path)
    assert report.dropped > 0
    demos = read_demonstrations(path)
    truth = report.simulation.transitions
    genuine = set(zip(truth.s.tolist(), truth.a.tolist(), truth.s_next.tolist()))
    got = list(zip(demos.transitions.s.tolist(), demos.transitions.a.tolist(), demos.transitions.s_next.tolist()))
    assert 0 < len(got) < len(truth)
    assert all(t in genuine for t in got)
    assert demos.stats.gap_splits > 0 and demos.stats.unpaired_poses + demos.stats.unpaired_actions > 0


def test_pose_noise_below_half_a_cell_keeps_the_cells(tmp_path):
    path = tmp_path / "noisy.mcap"
    report = simulate_to_bag(SimulationSettings(seed=2, demos=10, pose_noise=0.08, resolution=2.0, sample_rate=4.0), path)
    demos = read_demonstrations(path)
    assert _same(demos.transitions, report.simulation.transitions)
    assert demos.geometry.resolution == 2.0


# ------------------------------------------------------- rosbag2 compatibility


def test_schema_text_has_rosbag2_layout_and_matches_the_type_hash():
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    text = message_definition("nav_msgs/msg/OccupancyGrid")
    lines = text.splitlines()
    seps = [i for i, line in enumerate(lines) if set(line) == {"="}]
    assert seps and all(len(lines[i]) == 80 for i in seps)
    names = [lines[i + 1] for i in seps]
    assert names == [
        "MSG: nav_msgs/MapMetaData",
        "MSG: builtin_interfaces/Time",
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point",
        "MSG: geometry_msgs/Quaternion",
        "MSG: std_msgs/Header",
    ]
    # an independent parser rebuilds the types from our text alone, and their RIHS01 hash is the installed one
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, "nav_msgs/msg/OccupancyGrid"))
    assert store.hash_rihs01("nav_msgs/msg/OccupancyGrid") == type_hash("nav_msgs/msg/OccupancyGrid")
    assert type_hash("nav_msgs/msg/OccupancyGrid").startswith("RIHS01_")


def test_written_bag_has_ros2_profile_qos_and_statistics(sim_bag):
    from mcap.reader import make_reader

    path, _ = sim_bag
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == 30 * 32 + 60 + 2
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {"/" + t for t in TOPICS if t not in ("regions", "goal_candidates")}  # no regions layer, known goals
        for c in channels.values():
            assert c.message_encoding == "cdr"
            assert summary.schemas[c.schema_id].encoding == "ros2msg"
            assert c.metadata["topic_type_hash"] == type_hash(summary.schemas[c.schema_id].name)
        (latched,) = parse_qos(channels["/map"].metadata["offered_qos_profiles"])
        assert latched == Qos(durability="transient_local", depth=1)
        assert playback_qos(channels["/human/pose"].metadata["offered_qos_profiles"]) == Qos(depth=100)
        assert {m.name for m in reader.iter_metadata()} == {"rosbag2", "irld_ros"}


def test_rosbags_reads_our_bag_directory_with_correct_content(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path / "run1"
    report = simulate_to_bag(SimulationSettings(seed=4, demos=5), path)
    assert (path / "metadata.yaml").is_file() and (path / "run1_0.mcap").is_file()
    geometry = GridGeometry(7, 7)
    data = report.simulation.transitions
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/map"].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        poses = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=[conns["/human/pose"]])]
        grid = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=[conns["/map"]])][0]
        markers = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(connections=[conns["/human/episode"]])]
    first = [geometry.cell_center(*divmod(int(s), 7)) for s in data.s[data.episode == 0]]
    assert [(p.pose.position.x, p.pose.position.y) for p in poses[:15]] == first
    assert poses[0].header.frame_id == "map" and poses[0].header.stamp.sec == 1_700_000_000
    assert grid.info.width == 7 and grid.data.reshape(7, 7)[3, 3] == 0 and grid.data.reshape(7, 7)[2, 2] == 100
    assert markers == ["start", "end"] * 5


def test_rclpy_deserializes_our_messages(sim_bag):
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import deserialize_message

    path, report = sim_bag
    raw = next(m.data for m in BagReader(path).messages(["/human/action"]))
    msg = deserialize_message(raw, TwistStamped)
    a0 = int(report.simulation.transitions.a[0])
    expected = {0: (0.0, 2.0), 1: (2.0, 0.0), 2: (0.0, -2.0), 3: (-2.0, 0.0), 4: (0.0, 0.0)}[a0]  # one cell per 0.5 s
    assert (msg.twist.linear.x, msg.twist.linear.y) == expected


def test_reads_a_bag_written_by_rosbags(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    path = tmp_path / "from_rosbags"
    geometry = GridGeometry(7, 7)
    cells = [(0, 1), (0, 2), (0, 3), (1, 3)]
    actions = [1, 1, 2, 4]
    velocity = {1: (1.0, 0.0), 2: (0.0, -1.0), 4: (0.0, 0.0)}
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        pose_c = w.add_connection("/human/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        act_c = w.add_connection("/human/action", "geometry_msgs/msg/TwistStamped", typestore=store)
        ep_c = w.add_connection("/human/episode", "std_msgs/msg/String", typestore=store)
        w.write(ep_c, S - 1, store.serialize_cdr(T["std_msgs/msg/String"](data="start"), "std_msgs/msg/String"))
        for i, (cell, a) in enumerate(zip(cells, actions)):
            t = (i + 1) * S
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=i + 1, nanosec=0), frame_id="map")
            x, y = geometry.cell_center(*cell)
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            )
            w.write(
                pose_c,
                t,
                store.serialize_cdr(T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose), "geometry_msgs/msg/PoseStamped"),
            )
            vec = T["geometry_msgs/msg/Vector3"]
            twist = T["geometry_msgs/msg/Twist"](linear=vec(x=velocity[a][0], y=velocity[a][1], z=0.0), angular=vec(x=0.0, y=0.0, z=0.0))
            w.write(
                act_c,
                t,
                store.serialize_cdr(T["geometry_msgs/msg/TwistStamped"](header=header, twist=twist), "geometry_msgs/msg/TwistStamped"),
            )
        w.write(ep_c, 5 * S, store.serialize_cdr(T["std_msgs/msg/String"](data="end"), "std_msgs/msg/String"))
    with pytest.raises(BagError, match="no 'irld_ros' metadata record"):
        read_demonstrations(path)
    demos = read_demonstrations(path, tile_map=designed_map(), pairing=PairingSettings(episode_gap=1.5))  # samples 1 s apart
    assert demos.stats.episodes == 1
    np.testing.assert_array_equal(demos.transitions.s, [1, 2, 3])
    np.testing.assert_array_equal(demos.transitions.a, [1, 1, 2])
    np.testing.assert_array_equal(demos.transitions.s_next, [2, 3, 10])


def test_reads_the_rosbag2_recorded_talker_bag():
    with BagReader(FIXTURES / "talker") as bag:
        topic = bag.topics["/topic"]
        assert topic.type == "std_msgs/msg/String" and topic.message_count == 10
        assert parse_qos(topic.offered_qos_profiles)[0].durability == "volatile"
        texts = [m.msg.data for m in bag.messages(["/topic"], decode=True)]
        logs = [m.msg.name for m in bag.messages(["/rosout"], decode=True)]
    assert texts == [f"Hello, world! {i}" for i in range(10)]
    assert set(logs) == {"minimal_publisher"}
    assert bag.message_count == 20 and bag.end_ns - bag.start_ns == 4531096768


def test_reads_the_rosbag2_bare_mcap_with_types_not_installed():
    with BagReader(FIXTURES / "cdr_test_0.mcap") as bag:
        assert bag.topics["/test_topic"].type == "test_msgs/msg/BasicTypes"
        basic = [m.msg for m in bag.messages(["/test_topic"], decode=True)]
        arrays = [m.msg for m in bag.messages(["/array_topic"], decode=True)]
    assert len(basic) == 3 and len(arrays) == 4
    # the fixture's first CDR payload holds 123 ('{') at body offset 24, where int32_value lies after alignment
    assert basic[0].int32_value == 123 and basic[0].int64_value == 0
    assert len(arrays[0].float32_values) == 3


def test_rosbag2_fixture_without_demonstrations_names_the_missing_topic():
    with pytest.raises(BagError, match=r"has no 'human/pose' topic; it has \['/parameter_events', '/rosout', '/topic'\]"):
        read_demonstrations(FIXTURES / "talker", tile_map=designed_map())


# ------------------------------------------------------------------ bad bags


def _bag_with(path, topics, write):
    with BagWriter(path) as bag:
        for name, type_name in topics.items():
            bag.add_topic(name, type_name, Qos())
        write(bag)
    return path


def _pose(t, x, y):
    return {
        "header": {"stamp": {"sec": t // S, "nanosec": t % S}, "frame_id": "map"},
        "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"w": 1.0}},
    }


def _twist(t, vx, vy):
    return {
        "header": {"stamp": {"sec": t // S, "nanosec": t % S}, "frame_id": "map"},
        "twist": {"linear": {"x": vx, "y": vy, "z": 0.0}, "angular": {}},
    }


@pytest.mark.parametrize(
    "cut, match",
    [
        (lambda d: d[: len(d) // 2], "is truncated or corrupted: the file ends early"),
        (lambda d: d[:-30], "is truncated or corrupted"),
        (lambda d: b"", "is not an MCAP file"),
        (lambda d: d[:3000] + bytes(b ^ 0x5A for b in d[3000:3100]) + d[3100:], "is truncated or corrupted"),
    ],
    ids=["half", "no-footer", "empty", "flipped-chunk-bytes"],
)
def test_truncated_or_corrupted_bags_fail_clearly_and_estimate_writes_nothing(sim_bag, tmp_path, capsys, cut, match):
    path, _ = sim_bag
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(cut(path.read_bytes()))
    with pytest.raises(BagError, match=match):
        read_demonstrations(bad)
    out = tmp_path / "result.json"
    assert cli_main(["estimate", str(bad), "--method", "mle", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "irld-ros estimate: error: bag" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


def test_corrupted_ground_truth_record_is_detected(sim_bag, tmp_path):
    path, _ = sim_bag
    data = path.read_bytes()
    i = data.index(b"rewards:")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:i] + b"rewardz:" + data[i + 8 :])
    with pytest.raises(BagError, match="metadata record is corrupted"):
        read_demonstrations(bad)


def test_unknown_message_type_on_a_demonstration_topic(tmp_path):
    path = _bag_with(
        tmp_path / "wrong.mcap",
        {"/human/pose": "std_msgs/msg/String", "/human/action": "geometry_msgs/msg/TwistStamped"},
        lambda b: b.write("/human/pose", {"data": "x"}, log_time_ns=1),
    )
    with pytest.raises(
        BagError, match=r"topic '/human/pose' has message type 'std_msgs/msg/String'; expected geometry_msgs/msg/PoseStamped"
    ):
        read_demonstrations(path, tile_map=designed_map())


def test_undecodable_schema_encoding_is_an_unknown_message_type(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("geometry_msgs/msg/PoseStamped", "jsonschema", b"{}")
        cid = w.register_channel("/human/pose", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    with pytest.raises(
        BagError, match=r"topic '/human/pose' has unknown message type 'geometry_msgs/msg/PoseStamped' \(message encoding 'json'"
    ):
        list(BagReader(path).messages(decode=True))


def test_writer_rejects_types_that_are_not_installed_and_leaves_no_file(tmp_path):
    path = tmp_path / "x.mcap"
    with pytest.raises(BagError, match=r"unknown message type 'foo_msgs/msg/Bar'"):
        with BagWriter(path) as bag:
            bag.add_topic("/x", "foo_msgs/msg/Bar", Qos())
    assert list(tmp_path.iterdir()) == []


def test_missing_action_topic_reads_a_pose_only_track(tmp_path):
    path = _bag_with(
        tmp_path / "poses.mcap",
        {"/human/pose": "geometry_msgs/msg/PoseStamped"},
        lambda b: b.write("/human/pose", _pose(0, 0.5, 0.5), log_time_ns=1),
    )
    with pytest.raises(BagError, match=r"yields no usable transitions: 1 poses .* 0 actions"):  # one pose: no transition
        read_demonstrations(path, tile_map=designed_map())


def test_no_usable_transitions_reports_the_counts(tmp_path):
    def write(bag):
        for i in range(5):  # every action is stamped 10 ms after its pose: nothing pairs within the default 5 ms
            bag.write("/human/pose", _pose(i * S, 0.5 + i, 6.5), log_time_ns=i * S)
            bag.write("/human/action", _twist(i * S + 10_000_000, 1.0, 0.0), log_time_ns=i * S)

    path = _bag_with(
        tmp_path / "unpaired.mcap",
        {"/human/pose": "geometry_msgs/msg/PoseStamped", "/human/action": "geometry_msgs/msg/TwistStamped"},
        write,
    )
    with pytest.raises(BagError, match=r"yields no usable transitions: 5 poses .* 0 paired samples, 5 actions without a pose"):
        read_demonstrations(path, tile_map=designed_map())
    pairing = PairingSettings(pairing_tolerance=0.02, episode_gap=1.5)  # samples 1 s apart
    assert len(read_demonstrations(path, tile_map=designed_map(), pairing=pairing).transitions) == 4


def test_simulate_failure_leaves_no_partial_bag(tmp_path, monkeypatch):
    import irld_ros.bags.simulate as simulation

    def boom(*args, **kwargs):
        raise BagError("injected failure while writing")

    monkeypatch.setattr(simulation, "velocity_of_action", boom)
    with pytest.raises(BagError, match="injected"):
        simulate_to_bag(SimulationSettings(demos=2), tmp_path / "a.mcap")
    with pytest.raises(BagError, match="injected"):
        simulate_to_bag(SimulationSettings(demos=2), tmp_path / "adir")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- CLI


def test_cli_simulate_then_estimate_writes_json_and_figures(tmp_path, capsys):
    bag = tmp_path / "u.mcap"
    assert (
        cli_main(
            [
                "simulate",
                "--map",
                "unreachable",
                "--demos",
                "8",
                "--seed",
                "1",
                "--drop-rate",
                "0.05",
                "--pose-noise",
                "0.05",
                "--out",
                str(bag),
            ]
        )
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    out = tmp_path / "r.json"
    assert cli_main(["estimate", str(bag), "--method", "mle", "--out", str(out), "--figures", str(tmp_path / "fig")]) == 0
    result = json.loads(out.read_text())
    assert set(result) >= {"estimate", "metrics", "timing", "data", "config", "simulation"}
    assert result["simulation"]["drop_rate"] == 0.05
    assert result["estimate"]["tile_names"] == ["land", "pit"]
    assert result["data"]["pairing"]["paired"] < 8 * 16  # some messages were dropped
    assert (tmp_path / "fig" / "dynamics.png").stat().st_size > 0
    assert cli_main(["estimate", str(bag), "--out", str(tmp_path / "missing" / "r.json")]) == 2


def test_metadata_yaml_of_a_bag_directory_lists_every_topic(tmp_path):
    path = tmp_path / "d"
    simulate_to_bag(SimulationSettings(demos=2), path)
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["relative_file_paths"] == ["d_0.mcap"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {"/human/pose": 32, "/human/action": 32, "/human/episode": 4, "/map": 1, "/goal": 1}
    assert info["message_count"] == sum(counts.values())
