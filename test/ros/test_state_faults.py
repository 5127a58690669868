"""The node over Fast DDS when its state directory is damaged or its disk is full.

A transition log with one damaged record in the middle: the node restores every other
record and its diagnostics go WARN with the count.  A state directory on a real 256 KiB
tmpfs that fills up while transitions arrive: the node keeps accepting, diagnostics go
ERROR with the reason, ``~/save`` says why it fails, and once space is free again every
accepted transition reaches the log.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_util import Listener, Spinner, call_trigger, wait_for

from irld_ros.core.demos import Transitions
from irld_ros.core.geometry import GridGeometry
from irld_ros.node.buffers import TransitionRecord
from irld_ros.node.persistence import LOG_NAME, RECORD_SIZE, TransitionLog, decode_records, map_fingerprint
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.person import PersonPublisher

pytestmark = pytest.mark.ros

WARN, ERROR = "1", "2"


def _node(spinner: Spinner, name: str, state: Path) -> EstimatorNode:
    overrides = [
        Parameter("map_file", value="designed"),
        Parameter("method", value="mle"),
        Parameter("state_dir", value=str(state)),
        Parameter("diagnostics_period", value=0.1),
    ]
    return spinner.add(EstimatorNode(name, context=spinner.context, parameter_overrides=overrides))


def _episodes(data: Transitions, first: int, last: int) -> Transitions:
    keep = (data.episode >= first) & (data.episode < last)
    return Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep])


def test_a_damaged_log_is_recovered_and_reported(tmp_path, designed_simulation):
    tile_map, _, sim = designed_simulation
    t = sim.transitions
    records = [TransitionRecord(i, int(t.s[i]), int(t.a[i]), int(t.s_next[i]), int(t.episode[i]), 10**9 + i) for i in range(200)]
    state = tmp_path / "state"
    state.mkdir()
    log = TransitionLog(state, map_fingerprint(tile_map))
    log.open()
    log.append(records)
    log.close()
    data = bytearray((state / LOG_NAME).read_bytes())
    data[40 + 100 * RECORD_SIZE + 20] ^= 0xFF  # one byte of record 100
    (state / LOG_NAME).write_bytes(bytes(data))
    spinner = Spinner()
    try:
        listener = Listener(spinner.node("damage_client"), ns="/damaged_estimator")
        _node(spinner, "damaged_estimator", state)
        diag = wait_for(lambda: listener.diag(), 20, "the node's diagnostics")
        assert diag["_level"] == WARN and diag["log_skipped_records"] == "1", diag
        assert diag["_message"].startswith("transition log was damaged: 1 records skipped, the damaged file kept as "), diag
        assert diag["buffered_transitions"] == "199" and diag["accepted_transitions"] == "200"
        assert len(list(state.glob("transitions.log.damaged-*"))) == 1
        assert decode_records((state / LOG_NAME).read_bytes())[0] == records[:100] + records[101:]
    finally:
        spinner.close()


@contextlib.contextmanager
def _small_tmpfs(directory: Path, size: str):
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    directory.mkdir(parents=True)
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)], capture_output=True, text=True, check=False
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip()}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", "-l", str(directory)], check=False)


def _fill(directory: Path) -> Path:
    filler = directory / "filler"
    with open(filler, "wb", buffering=0) as f, contextlib.suppress(OSError):
        while True:
            f.write(b"\0" * 4096)
    return filler


def test_a_full_disk_keeps_the_node_running_and_loses_nothing(tmp_path, designed_simulation):
    tile_map, _, sim = designed_simulation
    first, second = _episodes(sim.transitions, 0, 5), _episodes(sim.transitions, 5, 25)
    n1, n = len(first), len(first) + len(second)
    with _small_tmpfs(tmp_path / "small", "256k") as small:
        state = small / "state"
        spinner = Spinner()
        try:
            client = spinner.node("full_disk_client")
            listener = Listener(client, ns="/full_disk_estimator")
            _node(spinner, "full_disk_estimator", state)
            person = PersonPublisher(client, tile_map, GridGeometry(7, 7))
            assert person.wait_for_subscribers(20) and person.handshake(listener.heard_episode_command, 20)
            t = person.publish_all(first, start_ns=client.get_clock().now().nanoseconds - 200 * 10**9)  # both batches in the past
            wait_for(lambda: listener.diag().get("accepted_transitions") == str(n1), 20, "the first transitions", detail=listener.diag)
            filler = _fill(small)
            person.publish_all(second, start_ns=t)
            wait_for(
                lambda: listener.diag().get("accepted_transitions") == str(n), 20, "transitions on the full disk", detail=listener.diag
            )
            diag = wait_for(lambda: (d := listener.diag()).get("_level") == ERROR and d, 10, "diagnostics at ERROR", detail=listener.diag)
            assert "No space left on device" in diag["_message"] and int(diag["log_pending_transitions"]) > 0, diag
            assert f"{diag['log_pending_transitions']} accepted transitions held in memory only, lost if the node stops" in diag["_message"]
            assert diag["buffered_transitions"] == str(n)
            response = call_trigger(client, "/full_disk_estimator/save")
            assert not response.success and "No space left on device" in response.message, response.message
            assert not (state / "estimate.json.tmp").exists() and not (state / "transitions.log.tmp").exists()
            filler.unlink()
            wait_for(lambda: listener.diag().get("log_pending_transitions") == "0", 10, "the retried write", detail=listener.diag)
            assert call_trigger(client, "/full_disk_estimator/update_now").success  # a snapshot that fits now
            wait_for(lambda: listener.diag().get("_level") not in (ERROR, None), 20, "diagnostics out of ERROR", detail=listener.diag)
            assert call_trigger(client, "/full_disk_estimator/save").success
            on_disk = decode_records((state / LOG_NAME).read_bytes())[0]
            assert [r.seq for r in on_disk] == list(range(n))
            assert np.array_equal([r.s for r in on_disk], np.concatenate([first.s, second.s]))
        finally:
            spinner.close()


def test_a_stop_on_a_full_disk_says_how_many_accepted_transitions_are_lost(tmp_path, designed_simulation, capfd):
    tile_map, _, sim = designed_simulation
    with _small_tmpfs(tmp_path / "small", "256k") as small:
        spinner = Spinner()
        try:
            client = spinner.node("full_stop_client")
            listener = Listener(client, ns="/full_stop_estimator")
            node = _node(spinner, "full_stop_estimator", small / "state")
            person = PersonPublisher(client, tile_map, GridGeometry(7, 7))
            assert person.wait_for_subscribers(20) and person.handshake(listener.heard_episode_command, 20)
            _fill(small)
            person.publish_all(_episodes(sim.transitions, 0, 10), start_ns=client.get_clock().now().nanoseconds - 200 * 10**9)
            diag = wait_for(lambda: int((d := listener.diag()).get("log_pending_transitions", "0")) > 0 and d, 20, "unwritten transitions")
            assert diag["_level"] == ERROR
            spinner.remove(node)  # the node stops while the disk is still full
            wait_for(lambda: "accepted transitions were never written and are lost" in capfd.readouterr().err, 10, "the shutdown line")
        finally:
            spinner.close()
