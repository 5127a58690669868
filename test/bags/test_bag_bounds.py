"""Bag metadata that is odd, hostile or oversized ends in one BagError sentence: a
``metadata.yaml`` whose fields have the wrong shape, is not UTF-8 or is a YAML bomb, and
an ``irld_ros`` metadata record whose ``map_yaml`` is a YAML bomb (core.bounds)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer

from irld_ros.bags import BagReader
from irld_ros.bags.demonstrations import METADATA_NAME, _digest, read_demonstrations
from irld_ros.bags.estimate import estimate_bag
from irld_ros.core import bounds
from irld_ros.core.errors import BagError

DESIGNED = Path(__file__).resolve().parents[2] / "bags" / "designed.mcap"

METADATA = {
    "rosbag2_bagfile_information": {
        "version": 8,
        "storage_identifier": "mcap",
        "relative_file_paths": ["designed.mcap"],
        "topics_with_message_count": [],
    }
}


def laughs(depth: int = 9) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, depth)]
    return "\n".join(lines) + f"\ntiles: *a{depth - 1}\nlegend: {{x: land}}\n"


def bag_dir(tmp_path: Path, text: str | bytes | None = None, **info) -> Path:
    """A bag directory: designed.mcap and a metadata.yaml (``info`` replaces its fields, or ``text`` is written as is)."""
    path = tmp_path / "bag"
    path.mkdir(exist_ok=True)
    shutil.copy(DESIGNED, path / "designed.mcap")
    if text is None:
        data = {"rosbag2_bagfile_information": METADATA["rosbag2_bagfile_information"] | info}
        text = yaml.safe_dump(data)
    (path / "metadata.yaml").write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def with_record(tmp_path: Path, record: dict[str, str]) -> Path:
    """designed.mcap copied record by record, with another ``irld_ros`` metadata record."""
    out = tmp_path / "record.mcap"
    with open(DESIGNED, "rb") as src, open(out, "wb") as dst:
        reader = make_reader(src)
        summary = reader.get_summary()
        writer = Writer(dst)
        writer.start(profile="ros2", library="test")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
            for cid, c in summary.channels.items()
        }
        for name, entries in ((m.name, dict(m.metadata)) for m in reader.iter_metadata()):
            writer.add_metadata(name, record if name == METADATA_NAME else entries)
        for _, channel, message in reader.iter_messages():
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()
    return out


def test_the_bag_directory_itself_reads(tmp_path):
    assert len(read_demonstrations(bag_dir(tmp_path)).transitions) == len(read_demonstrations(DESIGNED).transitions)


@pytest.mark.parametrize(
    ("info", "message"),
    [
        ({"topics_with_message_count": 7}, r"'topics_with_message_count' must be a list of topics, got 7"),
        ({"relative_file_paths": "designed.mcap"}, r"'relative_file_paths' must be a list of file names"),
        ({"relative_file_paths": [3]}, r"'relative_file_paths' must be a list of file names"),
        ({"relative_file_paths": ["nope.mcap"]}, r"lists files that are missing: \['nope.mcap'\]"),
        ({"storage_identifier": "sqlite3"}, r"uses storage 'sqlite3'; only 'mcap'"),
    ],
)
def test_metadata_fields_of_the_wrong_shape_are_one_sentence(tmp_path, info, message):
    with pytest.raises(BagError, match=message):
        BagReader(bag_dir(tmp_path, **info))


def test_odd_topic_entries_are_skipped(tmp_path):
    entries = [7, {"topic_metadata": 3}, {"topic_metadata": {"name": "/x"}, "message_count": float("inf")}, {"message_count": "n"}]
    reader = BagReader(bag_dir(tmp_path, topics_with_message_count=entries))
    assert reader.find_topic("human/pose") is not None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("7\n", "no 'rosbag2_bagfile_information' mapping"),
        ("rosbag2_bagfile_information: 7\n", "no 'rosbag2_bagfile_information' mapping"),
        ("rosbag2_bagfile_information: {\n", "metadata.yaml is not valid YAML"),
        (b"rosbag2_bagfile_information: {storage_identifier: mc\xe4p}\n", r"is not UTF-8 text \(byte 0xe4"),
        (laughs().replace("tiles:", "rosbag2_bagfile_information:"), "YAML aliases expand to more than the bound"),
        ("rosbag2_bagfile_information: " + "[" * 100 + "]" * 100 + "\n", "nested deeper than the bound"),
    ],
)
def test_odd_metadata_files_are_one_sentence(tmp_path, text, message):
    with pytest.raises(BagError, match=message) as err:
        read_demonstrations(bag_dir(tmp_path, text))
    assert "\n" not in str(err.value)


def test_metadata_file_larger_than_the_bound(tmp_path, monkeypatch):
    monkeypatch.setattr(bounds, "MAX_YAML_BYTES", 1000)
    with pytest.raises(BagError, match="bag metadata file .* is larger than the bound of 1000 bytes"):
        BagReader(bag_dir(tmp_path, "x: " + "y" * 2000))


@pytest.mark.parametrize("signed", [True, False])
def test_record_with_a_yaml_bomb_map_is_refused_before_it_is_built(tmp_path, signed):
    record = {"map_yaml": laughs()}
    if signed:
        record["sha256"] = _digest(record)
    bag = with_record(tmp_path, record)
    assert bag.stat().st_size < 100_000
    with pytest.raises(BagError, match=f"map_yaml: YAML aliases expand to more than the bound of {bounds.MAX_YAML_ALIAS_NODES} nodes"):
        read_demonstrations(bag)
    with pytest.raises(BagError, match="YAML aliases expand"):
        estimate_bag(bag, "mle", uncertainty="none")


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        (
            {
                "map_yaml": "tiles: [LLL]\nlegend: {L: land}\nrewards: [[0, 0, 1]]\n",
                "geometry_json": '{"height": 1, "width": 3, "origin_x": NaN}',
            },
            "origin_x must be a finite number",
        ),
        (
            {"map_yaml": "tiles: [LLL]\nlegend: {L: land}\nrewards: [[0, 0, 1]]\n", "true_probs_json": "[" * 100_000 + "]" * 100_000},
            "record is malformed",
        ),
        ({"map_yaml": "name: " + "n" * 1000 + "\ntiles: [LLL]\nlegend: {L: land}\nrewards: [[0, 0, 1]]\n"}, "longer than the bound of 256"),
    ],
)
def test_odd_records_are_one_sentence(tmp_path, entries, message):
    with pytest.raises(BagError, match=message) as err:
        read_demonstrations(with_record(tmp_path, entries))
    assert len(str(err.value)) < 1000


@pytest.mark.parametrize("command", ["estimate", "replay"])
def test_cli_on_a_bag_whose_metadata_counts_are_not_a_list_prints_one_sentence(tmp_path, command):
    bag = bag_dir(tmp_path, topics_with_message_count=7)
    args = [sys.executable, "-m", "irld_ros", command, str(bag)]
    if command == "estimate":
        args += ["--method", "mle", "--out", str(tmp_path / "out.json")]
    out = subprocess.run(args, capture_output=True, text=True, check=False, timeout=120)
    assert out.returncode != 0
    assert "'topics_with_message_count' must be a list of topics, got 7" in out.stderr
    assert "Traceback" not in out.stderr
