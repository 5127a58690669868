"""Seeded fuzz of user inputs: mutated map YAML files, byte-mutated copies of
bags/designed.mcap and mutated bag ``metadata.yaml`` files.

Every case must end in a clean :class:`~irld_ros.core.errors.IRLDError` of one line, or
in a correct result (a valid map; for a bag, the very demonstrations of the unmutated
bag), never in another exception, and within bounded memory (traced peak per case) and
time per case (a guard against hangs, far above what a case takes).
"""

from __future__ import annotations

import shutil
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml

from irld_ros.bags import BagReader
from irld_ros.bags.demonstrations import read_demonstrations
from irld_ros.bags.estimate import estimate_bag
from irld_ros.core.errors import IRLDError
from irld_ros.core.gridworld import TileMap
from irld_ros.core.maps.grid_yaml import map_to_dict
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.thesis import designed_map

DESIGNED = Path(__file__).resolve().parents[2] / "bags" / "designed.mcap"
PEAK_BYTES = 256 * 2**20
"""Most memory one case may trace (the designed bag is 60 KB; its decoded messages a few MB)."""
CASE_SECONDS = 20.0
"""A case taking longer than this is taken as a hang."""

YAML_PIECES = [
    b"&a ",
    b"*a",
    b"[",
    b"]",
    b"{",
    b"}",
    b": ",
    b"- ",
    b"!!python/object ",
    b"\t",
    b"\x00",
    b"\xff",
    b"1e400",
    b".nan",
    b"-1",
    b"'",
    b'"',
]


def mutate(data: bytes, rng: np.random.Generator, pieces: list[bytes] | None = None) -> bytes:
    """One to four random edits: flip a byte, delete a span, duplicate a span, insert a piece."""
    out = bytearray(data)
    for _ in range(int(rng.integers(1, 5))):
        kind = int(rng.integers(4 if pieces else 3))
        i = int(rng.integers(len(out))) if out else 0
        if kind == 0 and out:
            out[i] = int(rng.integers(256))
        elif kind == 1:
            del out[i : i + int(rng.integers(1, 16))]
        elif kind == 2:
            out[i:i] = out[i : i + int(rng.integers(1, 64))] * int(rng.integers(1, 8))
        elif pieces:
            out[i:i] = pieces[int(rng.integers(len(pieces)))]
    return bytes(out)


def run_case(fn, what: str):
    """``fn()``'s result, or the IRLDError it raised; fails on any other exception, a
    message of more than one line, or a case beyond the memory or time bound."""
    tracemalloc.reset_peak()
    t0 = time.monotonic()
    try:
        result = fn()
    except IRLDError as exc:
        result = exc
        assert "\n" not in str(exc) and str(exc), f"{what}: an error message of more than one line: {str(exc)[:300]!r}"
    except Exception as exc:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{what}: {type(exc).__name__} instead of a clean error: {str(exc)[:300]}")
    elapsed = time.monotonic() - t0
    _, peak = tracemalloc.get_traced_memory()
    assert peak < PEAK_BYTES, f"{what}: traced {peak / 2**20:.0f} MB"
    assert elapsed < CASE_SECONDS, f"{what}: took {elapsed:.1f} s"
    return result


@pytest.fixture()
def traced():
    tracemalloc.start()
    yield
    tracemalloc.stop()


def test_mutated_map_files(tmp_path, traced):
    rng = np.random.default_rng(20261215)
    example = b"tiles: [LLLLL, LPPPL, LPLPL, LPPPL, LLLLL]\nlegend: {L: land, P: pit, M: mud}\ngoals: [{cell: [2, 2], reward: 10}]\nstarts: [[0, 0], [4, 4]]\nwrap: true\ndynamics: {land: {slip: 0.2}, pit: stuck}\n"
    bases = [yaml.safe_dump(map_to_dict(designed_map()), sort_keys=False).encode(), example]
    outcomes = {"error": 0, "map": 0}
    for case in range(240):
        path = tmp_path / f"map{case}.yaml"
        path.write_bytes(mutate(bases[case % 2], rng, YAML_PIECES))
        result = run_case(lambda p=path: load_map(p), f"map case {case}")
        if isinstance(result, TileMap):
            outcomes["map"] += 1
            assert result.tiles.shape == result.rewards.shape and result.starts.shape[1] == 2
            assert 0 <= result.tiles.min() and result.tiles.max() < result.n_tile_types
            assert np.isfinite(result.rewards).all() and result.rewards.max() > result.rewards.min()
        else:
            outcomes["error"] += 1
    assert outcomes["error"] > 0 and outcomes["map"] > 0, outcomes


def _same_demonstrations(a, b) -> bool:
    return all(np.array_equal(getattr(a.transitions, f), getattr(b.transitions, f)) for f in ("s", "a", "s_next", "episode"))


@pytest.mark.slow
def test_byte_mutated_bags(tmp_path, traced):
    rng = np.random.default_rng(7)
    data = DESIGNED.read_bytes()
    reference = read_demonstrations(DESIGNED)
    reference_theta = np.asarray(estimate_bag(DESIGNED, "mle", uncertainty="none")["estimate"]["theta_probs"])
    outcomes = {"error": 0, "same": 0}
    estimated = 0
    for case in range(100):
        path = tmp_path / f"bag{case}.mcap"
        path.write_bytes(mutate(data, rng))
        result = run_case(lambda p=path: read_demonstrations(p), f"bag case {case}")
        if isinstance(result, IRLDError):
            outcomes["error"] += 1
            continue
        assert _same_demonstrations(result, reference), f"bag case {case}: different demonstrations from a mutated bag"
        outcomes["same"] += 1
        if estimated < 3:  # the whole offline path on a few of the readable ones
            estimated += 1
            out = run_case(lambda p=path: estimate_bag(p, "mle", uncertainty="none"), f"bag case {case} estimate")
            np.testing.assert_allclose(np.asarray(out["estimate"]["theta_probs"]), reference_theta)
    assert outcomes["error"] > 0, outcomes


@pytest.mark.slow
def test_mutated_bag_metadata_files(tmp_path, traced):
    rng = np.random.default_rng(11)
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copy(DESIGNED, bag / "designed.mcap")
    info = {
        "version": 8,
        "storage_identifier": "mcap",
        "relative_file_paths": ["designed.mcap"],
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": "/human/pose",
                    "type": "geometry_msgs/msg/PoseStamped",
                    "offered_qos_profiles": "- depth: 0\n  history: 3\n",
                },
                "message_count": 750,
            }
        ],
    }
    text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False).encode()
    reference = BagReader(DESIGNED)
    outcomes = {"error": 0, "same": 0}
    for case in range(100):
        (bag / "metadata.yaml").write_bytes(mutate(text, rng, YAML_PIECES))
        result = run_case(lambda: BagReader(bag), f"metadata case {case}")
        if isinstance(result, IRLDError):
            outcomes["error"] += 1
            continue
        assert set(result.topics) == set(reference.topics) and result.message_count == reference.message_count, f"metadata case {case}"
        outcomes["same"] += 1
        if outcomes["same"] <= 3:  # the whole reading path on a few of the readable ones
            demos = run_case(lambda: read_demonstrations(bag), f"metadata case {case} demonstrations")
            assert _same_demonstrations(demos, read_demonstrations(DESIGNED)), f"metadata case {case}: different demonstrations"
    assert outcomes["error"] > 0 and outcomes["same"] > 0, outcomes
