"""After a restart the node updates at once when the buffer holds more than the restored estimate used.

Over DDS, the node a subprocess: one episode, ``~/update_now`` (the snapshot uses it), three
more episodes with every update trigger off, a clean stop; the restarted node, with no
input and no call, publishes an estimate from all four episodes.  A restart whose
snapshot used every buffered transition restores it and runs no update.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
from ros_util import Listener, Spinner, call_trigger, started_node, wait_for

from irld_ros.core.demos import Transitions, simulate_demos
from irld_ros.core.dynamics import true_dynamics
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.ros.person import PersonPublisher


def _episodes(data: Transitions, first: int, last: int) -> Transitions:
    keep = (data.episode >= first) & (data.episode < last)
    return Transitions(data.s[keep], data.a[keep], data.s_next[keep], data.episode[keep])


@pytest.mark.ros
@pytest.mark.slow
def test_restart_updates_when_the_buffer_outgrew_the_snapshot(tmp_path):
    tile_map = designed_map()
    sim = simulate_demos(tile_map, true_dynamics(tile_map), beta=5.0, gamma=0.9, n_demos=4, length=15, rng=np.random.default_rng(4))
    args = ["--ros-args", "-p", "map_file:=designed", "-p", "method:=mle", "-p", f"state_dir:={tmp_path / 'state'}"]
    args += ["-p", "diagnostics_period:=0.1", "-p", "update_on_episode_end:=false", "-p", "update_period:=0.0", "-p", "update_every:=0"]
    spinner = Spinner()
    procs = []
    try:
        client = spinner.node("restart_update_client")
        listener = Listener(client)
        person = PersonPublisher(client, tile_map, GridGeometry(*tile_map.shape))

        def start(log: str):
            return started_node(args, listener, procs, log=tmp_path / log)

        def stop(proc, log: str) -> None:
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0, (tmp_path / log).read_text()

        proc = start("node1.log")
        assert person.wait_for_subscribers(30.0)
        assert person.handshake(listener.heard_episode_command, 30.0), "the node never heard us"
        first = _episodes(sim.transitions, 0, 1)
        end = person.publish_all(first, episode_gap_s=0.2, start_ns=client.get_clock().now().nanoseconds - int(10e9))
        wait_for(lambda: listener.diag().get("accepted_transitions") == str(len(first.s)), 30, "the first episode", detail=listener.diag)
        assert call_trigger(client, "/estimator/update_now").success
        wait_for(lambda: listener.diag().get("estimate_seq") == str(len(first.s) - 1), 30, "the first estimate", detail=listener.diag)
        person.publish_all(_episodes(sim.transitions, 1, 4), episode_gap_s=0.2, start_ns=end)  # stamps after the first's
        total = len(sim.transitions.s)
        wait_for(lambda: listener.diag().get("accepted_transitions") == str(total), 30, "all four episodes", detail=listener.diag)
        assert listener.fresh_diag()["estimate_seq"] == str(len(first.s) - 1), "an update ran with every trigger off"
        stop(proc, "node1.log")

        proc = start("node2.log")  # restored: the snapshot of 1 episode, the log of 4
        diag = wait_for(
            lambda: (d := listener.fresh_diag()).get("estimate_seq") == str(total - 1) and d,
            60,
            "the start-up update on every buffered transition",
            detail=listener.diag,
        )
        assert diag["buffered_transitions"] == str(total)
        assert diag["last_update_result"].startswith("ok:"), diag["last_update_result"]
        stop(proc, "node2.log")

        proc = start("node3.log")  # the snapshot used everything: restored, no update
        for _ in range(10):
            diag = listener.fresh_diag()
            assert diag["updates"] == "0" and diag["estimate_seq"] == str(total - 1), diag
            assert diag["last_update_result"].startswith("restored from"), diag["last_update_result"]
        stop(proc, "node3.log")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        spinner.close()
