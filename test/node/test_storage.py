"""The node's files for its map (irld_ros.node.storage): a saved estimate is restored only when it can be trusted."""

from __future__ import annotations

import json
import logging
from dataclasses import replace

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.estimators import Estimate
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.buffers import TransitionRecord
from irld_ros.node.persistence import SNAPSHOT_NAME, SnapshotDamaged, StateDir, check_snapshot, map_fingerprint, read_snapshot
from irld_ros.node.storage import NodeStorage
from irld_ros.node.worker import CurrentEstimate

TILE_MAP = designed_map()


def estimate() -> Estimate:
    """An estimate of the designed map (2 tile types, 49 states): land moves as intended with 0.8."""
    probs = np.full((2, 5, 5), 0.05)
    for a in range(5):
        probs[:, a, a] = 0.8
    return Estimate(
        method="mle",
        tile_names=("land", "pit"),
        theta=np.log(probs),
        probs=probs,
        prob_std=np.full((2, 5, 5), 0.01),
        information_share=np.ones(2),
        identifiable=np.ones(2, dtype=bool),
        reward=np.zeros(49),
        Q=np.zeros((49, 5)),
        V=np.zeros(49),
        pi=np.full((49, 5), 0.2),
        log_likelihood={"total": -1.0},
        iterations=1,
        converged=True,
        wall_time_s=0.1,
    )


@pytest.fixture
def storage(tmp_path):
    """A NodeStorage of the designed map with a saved estimate (the node's own file)."""
    store = NodeStorage(StateDir(tmp_path / "state"), logging.getLogger("test_storage"))
    store.open_log(TILE_MAP)
    current = CurrentEstimate()
    current.estimate, current.seq, current.stamp_ns, current.n_transitions = estimate(), 9, 123, 10
    store.write_snapshot(current, EstimatorConfig(method="mle"))
    yield store
    store.release()


def test_the_nodes_own_snapshot_is_restored(storage):
    current = CurrentEstimate()
    storage.restore(current, TILE_MAP)
    assert current.estimate is not None and current.seq == 9 and not storage.snapshot_set_aside
    np.testing.assert_array_equal(current.estimate.probs, estimate().probs)


def edit(storage: NodeStorage, change) -> None:
    path = storage.path / SNAPSHOT_NAME
    d = json.loads(path.read_text())
    change(d)
    path.write_text(json.dumps(d))


def test_an_edited_snapshot_is_set_aside_and_not_restored(storage, caplog):
    def land_stays(d):
        d["probs"][0] = [[0, 0, 0, 0, 1]] * 5  # valid JSON, valid probabilities: land shown as 100

    edit(storage, land_stays)
    current = CurrentEstimate()
    with caplog.at_level(logging.WARNING):
        storage.restore(current, TILE_MAP)
    assert current.estimate is None
    assert "sha256 does not match" in storage.snapshot_set_aside and "refitted from the transition log" in caplog.text
    assert not (storage.path / SNAPSHOT_NAME).exists()
    kept = [p for p in storage.path.iterdir() if p.name.startswith(SNAPSHOT_NAME + ".untrusted-")]
    assert len(kept) == 1 and json.loads(kept[0].read_text())["probs"][0][0] == [0, 0, 0, 0, 1]


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda d: d.__setitem__("probs", [[[float("nan")] * 5] * 5] * 2), "not finite"),
        (lambda d: d.__setitem__("probs", [[[0.2] * 5] * 5]), "shape"),
        (lambda d: d.pop("theta"), "missing or malformed"),
        (lambda d: d.__setitem__("last_seq", "nine"), "missing or malformed"),
        (lambda d: d.__setitem__("Q", [[0.0] * 5] * 3), "states"),
    ],
    ids=["nan", "shape", "missing_key", "wrong_type", "states"],
)
def test_a_snapshot_with_a_valid_checksum_but_unusable_content_is_set_aside(storage, change, reason):
    """Written with a correct sha256 (as a buggy writer would): the content checks still refuse it, without a traceback."""
    from irld_ros.node.persistence import write_snapshot

    d = read_snapshot(storage.path, storage.fingerprint)
    assert d is not None
    change(d)
    write_snapshot(storage.path, d)
    assert reason in check_snapshot(read_snapshot(storage.path, storage.fingerprint), n_tile_types=2, n_states=49)
    current = CurrentEstimate()
    storage.restore(current, TILE_MAP)
    assert current.estimate is None and reason in storage.snapshot_set_aside


def test_a_torn_or_garbage_snapshot_is_damaged_not_a_traceback(storage):
    (storage.path / SNAPSHOT_NAME).write_text('{"version": 2, "probs": [')
    with pytest.raises(SnapshotDamaged, match="not JSON"):
        read_snapshot(storage.path, map_fingerprint(TILE_MAP))
    current = CurrentEstimate()
    storage.restore(current, TILE_MAP)
    assert current.estimate is None and "not JSON" in storage.snapshot_set_aside


def test_another_map_and_back_brings_back_the_transitions_and_the_goals(tmp_path):
    """A map that differs by one cell sets nothing aside for good: its log and task table are
    kept under its own names while the other map is in use, and come back with it."""
    tiles = TILE_MAP.tiles.copy()
    tiles[0, 0] = 1  # a pit where there was land
    other = replace(TILE_MAP, tiles=tiles)
    store = NodeStorage(StateDir(tmp_path / "state"), logging.getLogger("test_storage"))
    log, records = store.open_log(TILE_MAP)
    assert records == []
    store.task_of(TILE_MAP)
    log.append([TransitionRecord(i, 1, 1, 2, 0, 1_000 + i) for i in range(273)])
    log.close()
    log, records = store.open_log(other)
    assert records == [] and store.fingerprint != map_fingerprint(TILE_MAP)
    store.task_of(replace(other, rewards=np.roll(other.rewards, 1)))  # the other map's own goal
    log.close()
    log, records = store.open_log(TILE_MAP)
    assert [r.seq for r in records] == list(range(273))
    assert len(store.tasks) == 1 and np.array_equal(store.tasks.rewards[0], TILE_MAP.rewards.reshape(-1))
    log.close()
    log, records = store.open_log(other)
    assert records == [] and len(store.tasks) == 1 and store.tasks.find(np.roll(other.rewards, 1)) == 0
    log.close()
    store.release()
