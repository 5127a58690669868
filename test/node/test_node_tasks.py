"""The node's task table (irld_ros.node.tasks) and its storage: goals as tasks, kept beside the log."""

from __future__ import annotations

import logging
import struct
import zlib

import numpy as np
import pytest

from irld_ros.core.demos import Transitions
from irld_ros.core.errors import IRLDError
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.tasks import TaskUnionMap
from irld_ros.node import tasks as T
from irld_ros.node.persistence import LOG_NAME, StateDir, map_fingerprint
from irld_ros.node.persistence.records import MAGIC_V1
from irld_ros.node.storage import NodeStorage


def _goal(tile_map, cell, reward=10.0):
    r = np.zeros(tile_map.shape)
    r[cell] = reward
    return r


def test_a_goal_is_a_task_once_and_the_fit_uses_the_tasks_the_data_have():
    tm = designed_map()
    table = T.TaskTable()
    assert [table.add(_goal(tm, c)) for c in [(0, 0), (6, 6), (0, 0), (3, 3)]] == [0, 1, 0, 2]
    data = Transitions([1, 2, 3], [0, 1, 2], [2, 3, 4], [0, 1, 1], task=[2, 0, 2])
    fitted, codes = table.fit_map(tm, data.task)
    assert isinstance(fitted, TaskUnionMap) and fitted.n_tasks == 2
    assert codes == {0: 0, 2: 1}
    np.testing.assert_array_equal(fitted.task_rewards[1], _goal(tm, (3, 3)).reshape(-1))
    one, codes = table.fit_map(tm, np.array([1, 1]))
    assert not isinstance(one, TaskUnionMap) and codes == {1: 0}
    np.testing.assert_array_equal(one.rewards, _goal(tm, (6, 6)))
    with pytest.raises(IRLDError, match=r"task codes \[5\] but the task table has 3 tasks and 0 candidate sets"):
        table.fit_map(tm, np.array([5]))


def test_the_table_is_bounded_and_round_trips_its_file(tmp_path):
    tm = designed_map()
    table = T.TaskTable()
    for i in range(T.MAX_TASKS):
        table.add(_goal(tm, divmod(i % 49, 7), 1.0 + i))
    with pytest.raises(IRLDError, match=f"already has {T.MAX_TASKS} goals"):
        table.add(_goal(tm, (0, 0), -1.0))
    fp = map_fingerprint(tm)
    table.save(tmp_path, fp)
    back = T.TaskTable.load(tmp_path, fp, tm.n_states)
    assert len(back) == T.MAX_TASKS and all(np.array_equal(a, b) for a, b in zip(back.rewards, table.rewards))
    assert len(T.TaskTable.load(tmp_path, bytes(32), tm.n_states)) == 0  # another map's table is not this one's
    (tmp_path / T.TASKS_NAME).write_text("{not json")
    assert len(T.TaskTable.load(tmp_path, fp, tm.n_states)) == 0


def test_the_fingerprint_ignores_the_goal():
    tm = designed_map()
    other = tm.__class__(**{**tm.__dict__, "rewards": _goal(tm, (1, 1))})
    assert map_fingerprint(tm) == map_fingerprint(other)
    assert map_fingerprint(tm, with_rewards=True) != map_fingerprint(other, with_rewards=True)


def test_an_older_log_of_the_same_goal_becomes_task_0_with_every_record(tmp_path):
    tm = designed_map()
    payloads = [struct.pack("<qqqqqq", i, i % 49, i % 5, (i + 1) % 49, i // 10, 10**9 + i) for i in range(25)]
    data = MAGIC_V1 + map_fingerprint(tm, with_rewards=True) + b"".join(struct.pack("<II", 48, zlib.crc32(p)) + p for p in payloads)
    (tmp_path / LOG_NAME).write_bytes(data)
    storage = NodeStorage(StateDir(tmp_path), logging.getLogger("test"))
    try:
        store, records = storage.open_log(tm)
        assert len(records) == 25 and {r.task for r in records} == {0}
        assert len(storage.tasks) == 1 and storage.task_of(tm) == 0
        other = tm.__class__(**{**tm.__dict__, "rewards": _goal(tm, (1, 1))})
        assert storage.task_of(other) == 1 and (tmp_path / T.TASKS_NAME).exists()
        store.close()
    finally:
        storage.release()


def test_logged_tasks_whose_goals_were_lost_are_kept_as_the_maps_goal(tmp_path):
    from irld_ros.node.buffers import TransitionRecord
    from irld_ros.node.persistence import TransitionLog

    tm = designed_map()
    log = TransitionLog(tmp_path, map_fingerprint(tm))
    log.open()
    log.append([TransitionRecord(i, i, 0, i + 1, 0, 10**9 + i, task=3) for i in range(5)])
    log.close()  # and no tasks.json: it was lost
    storage = NodeStorage(StateDir(tmp_path), logging.getLogger("test"))
    try:
        store, records = storage.open_log(tm)
        assert len(records) == 5 and {r.task for r in records} == {0} and len(storage.tasks) == 1
        store.close()
        store, again = storage.open_log(tm)  # the log was rewritten: the same on the next start
        assert again == records
        store.close()
    finally:
        storage.release()


def test_candidate_sets_are_tasks_and_a_code_the_fit_marginalises():
    tm = designed_map()
    table = T.TaskTable()
    table.add(_goal(tm, (0, 0)))
    code = table.add_candidates([_goal(tm, (6, 6)), _goal(tm, (0, 0)), _goal(tm, (3, 3))])
    assert code == -1 and table.candidate_sets == [(1, 0, 2)] and len(table) == 3
    assert table.add_candidates([_goal(tm, (6, 6)), _goal(tm, (0, 0)), _goal(tm, (3, 3))]) == -1  # the same set
    assert table.add_candidates([_goal(tm, (3, 3)), _goal(tm, (1, 1))]) == -2
    fitted, codes = table.fit_map(tm, np.array([0, -2, -2]))  # task 0 known, set 1 = tasks (2, 3) hidden
    assert isinstance(fitted, TaskUnionMap) and fitted.n_tasks == 3
    assert codes == {0: 0, 2: 1, 3: 2, -2: -1} and fitted.candidate_sets == ((1, 2),)
    hidden_only, codes = table.fit_map(tm, np.array([-1]))
    assert hidden_only.n_tasks == 3 and hidden_only.candidate_sets == ((1, 0, 2),) and codes[-1] == -1


def _corners_map():
    """A 4 x 4 land map that lists three goals and no candidate."""
    from irld_ros.core.maps.grid_yaml import parse_map

    goals = [{"cell": list(c), "reward": 10} for c in [(0, 3), (3, 3), (3, 0)]]
    return parse_map({"tiles": ["LLLL"] * 4, "legend": {"L": "land"}, "wrap": False, "goals": goals}, "corners.yaml")


def test_a_map_file_listing_several_goals_starts_a_hidden_goal_among_them_as_the_bag_reader_does(tmp_path, caplog):
    from irld_ros.core.geometry import GridGeometry
    from irld_ros.node.ingest import Ingest
    from irld_ros.node.settings import NodeSettings

    tm = _corners_map()
    ingest = Ingest(NodeSettings(), on_update_due=lambda: None)
    storage = NodeStorage(StateDir(tmp_path), logging.getLogger("test"))
    try:
        store, records = storage.open_log(tm)
        ingest.switch_map(tm, GridGeometry(4, 4), store, records)
        with caplog.at_level(logging.WARNING, logger="test"):
            storage.start_map_task(ingest, tm)
        assert ingest.task == -1 and storage.tasks.candidate_sets == [(0, 1, 2)]
        assert [r for r in caplog.messages if "lists 3 goals" in r and "candidates" in r]
        reader_table = T.TaskTable()
        assert T.map_task(reader_table, tm) == ingest.task  # the bag reader's start on the same map
        assert all(np.array_equal(a, b) for a, b in zip(reader_table.rewards, storage.tasks.rewards))
        assert all(np.count_nonzero(r) == 1 for r in storage.tasks.rewards)  # one goal each, never the three merged
        store.close()
    finally:
        storage.release()
