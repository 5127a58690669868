"""Crash safety: SIGKILL between and during updates, restart, nothing accepted is lost.

The node runs as a subprocess (``.venv/lib/irld_ros/estimator``); the test feeds it over
DDS, kills it with SIGKILL and restarts it on the same state directory.
"""

from __future__ import annotations

import json
import signal
import struct

import numpy as np
import pytest
from ros_util import Listener, Spinner, node_process, wait_for

from irld_ros.core.demos import Transitions, simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.buffers import TransitionRecord
from irld_ros.node.persistence import TransitionLog, decode_records, encode_record
from irld_ros.ros.person import PersonPublisher


def _args(state, method: str) -> list[str]:
    return [
        "--ros-args",
        "-p",
        "map_file:=designed",
        "-p",
        f"method:={method}",
        "-p",
        f"state_dir:={state}",
        "-p",
        "diagnostics_period:=0.1",
    ]


def _episodes(data: Transitions, first: int, last: int) -> Transitions:
    keep = (data.episode >= first) & (data.episode < last)
    return Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep])


def _log_records(state) -> int:
    data = (state / "transitions.log").read_bytes()
    records, end = decode_records(data)
    assert end == len(data), "the log has a torn tail after a clean stop"
    return len(records)


@pytest.mark.ros
@pytest.mark.slow
def test_sigkill_between_and_during_updates_loses_nothing(tmp_path):
    state = tmp_path / "state"
    tile_map = designed_map()
    sim = simulate_demos(
        tile_map,
        true_dynamics(tile_map),
        beta=5.0,
        gamma=0.9,
        n_demos=30,
        length=15,
        rng=np.random.default_rng(3),
        reject_tile_types=("pit",),
    )
    spinner = Spinner()
    client = spinner.node("crash_client")
    person = PersonPublisher(client, tile_map, GridGeometry(7, 7))
    procs = []

    def readers() -> set[bytes]:
        return {
            bytes(i.endpoint_gid)
            for t in ("/human/pose", "/human/action", "/human/episode")
            for i in client.get_subscriptions_info_by_topic(t)
        }

    def start(method: str) -> Listener:
        listener = Listener(spinner.node(f"crash_listener_{len(procs)}"))
        before = readers()
        procs.append(node_process(_args(state, method), log=tmp_path / f"node{len(procs)}.log"))

        # a killed node's readers may stay discovered for a while: wait for three new ones,
        # and for our writers to have matched every reader the graph shows
        def matched() -> bool:
            pubs = {"/human/pose": person.pose, "/human/action": person.action, "/human/episode": person.episode}
            return len(readers() - before) >= 3 and all(
                p.get_subscription_count() >= len(client.get_subscriptions_info_by_topic(t)) for t, p in pubs.items()
            )

        wait_for(matched, 30, "the restarted node's subscriptions")
        assert person.handshake(listener.heard_episode_command, 20), "the node never heard us"
        return listener

    def kill() -> None:
        procs[-1].send_signal(signal.SIGKILL)
        procs[-1].wait(timeout=10)

    try:
        # 1. MLE updates after every episode; SIGKILL when idle (between updates)
        listener = start("mle")
        first = _episodes(sim.transitions, 0, 20)
        person.publish_all(first)
        n1 = len(first)
        wait_for(
            lambda: listener.diag().get("accepted_transitions") == str(n1)
            and listener.diag().get("new_transitions_since_update") == "0"
            and listener.diag().get("update_running") == "false",
            30,
            "all transitions accepted and fitted",
            detail=listener.diag,
        )
        published = list(listener.person_model[-1].probs)
        kill()
        listener = start("mle")
        wait_for(
            lambda: listener.person_model and listener.diag().get("buffered_transitions"), 20, "the republished estimate after restart"
        )
        assert list(listener.person_model[0].probs) == published, "the restarted node must republish the last estimate at once"
        assert listener.diag()["buffered_transitions"] == str(n1)
        assert listener.diag()["accepted_transitions"] == str(n1)
        kill()

        # 2. the neural method (slow: an update of 3-5 s on this small map, where ED's takes 0.05 s and is
        # rarely caught running): SIGKILL while an update runs
        listener = start("neural")
        wait_for(lambda: listener.person_model, 20, "the republished estimate")
        assert list(listener.person_model[0].probs) == published
        second = _episodes(sim.transitions, 20, 30)
        person.publish_all(second)
        n2 = n1 + len(second)
        wait_for(lambda: listener.diag().get("accepted_transitions") == str(n2), 20, "the second batch accepted")
        wait_for(lambda: listener.diag().get("update_running") == "true", 30, "a neural update to be running")
        kill()
        on_disk = json.loads((state / "estimate.json").read_text())
        listener = start("neural")
        wait_for(
            lambda: listener.person_model and listener.diag().get("buffered_transitions"),
            20,
            "the republished estimate after the second restart",
        )
        # the update on all n2 transitions was running when the node died: it left no snapshot
        assert on_disk["last_seq"] < n2 - 1, "the kill came after the update finished; make the update longer"
        first = np.array(listener.person_model[0].probs)
        if not np.array_equal(first, np.array(on_disk["probs"]).reshape(-1)):
            # the node republishes the snapshot at once and, since its buffer holds transitions the
            # snapshot did not use, updates at start-up; a latched subscriber may hear only that update
            wait_for(lambda: listener.diag().get("estimate_seq") == str(n2 - 1), 60, "the start-up update on every transition")
        elif on_disk["last_seq"] == n1 - 1:  # no neural update finished before the kill: the MLE estimate
            assert list(first) == published
        assert listener.diag()["buffered_transitions"] == str(n2), "every accepted transition survives SIGKILL"

        # 3. SIGTERM: clean shutdown, log closed without a torn tail
        procs[-1].send_signal(signal.SIGTERM)
        assert procs[-1].wait(timeout=20) == 0
        assert _log_records(state) == n2
        text = (tmp_path / f"node{len(procs) - 1}.log").read_text()
        assert "Traceback" not in text, text
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        spinner.close()


def _record(i: int) -> TransitionRecord:
    return TransitionRecord(seq=i, s=i % 49, a=i % 5, s_next=(i + 1) % 49, episode=i // 15, stamp_ns=1_000_000_000 + i)


def test_torn_last_record_is_dropped(tmp_path):
    fp = bytes(range(32))
    log = TransitionLog(tmp_path, fp)
    assert log.open() == []
    log.append([_record(i) for i in range(10)])
    log.close()
    full = (tmp_path / "transitions.log").read_bytes()
    torn = full + encode_record(_record(10))[:-3]  # a write cut short by a crash
    (tmp_path / "transitions.log").write_bytes(torn)
    log = TransitionLog(tmp_path, fp)
    assert log.open() == [_record(i) for i in range(10)]
    assert log.torn_bytes == len(torn) - len(full)
    assert (tmp_path / "transitions.log").read_bytes() == full
    log.append([_record(10)])
    log.close()
    assert len(decode_records((tmp_path / "transitions.log").read_bytes())[0]) == 11


def test_corrupt_record_checksum_skips_only_that_record(tmp_path):
    fp = bytes(32)
    log = TransitionLog(tmp_path, fp)
    log.open()
    log.append([_record(i) for i in range(5)])
    log.close()
    data = bytearray((tmp_path / "transitions.log").read_bytes())
    rec = len(encode_record(_record(0)))
    offset = 40 + 3 * rec + 8 + 2  # a payload byte of the fourth record
    data[offset] ^= 0xFF
    (tmp_path / "transitions.log").write_bytes(bytes(data))
    assert TransitionLog(tmp_path, fp).open() == [_record(i) for i in range(5) if i != 3]


def test_log_of_another_map_is_kept_and_comes_back(tmp_path):
    log = TransitionLog(tmp_path, bytes(32))
    log.open()
    log.append([_record(0)])
    log.close()
    other = TransitionLog(tmp_path, bytes([1]) * 32)
    assert other.open() == [] and other.moved_aside is None
    other.close()
    again = TransitionLog(tmp_path, bytes(32))
    assert again.open() == [_record(0)]
    again.close()
    assert struct.calcsize("<II") == 8
