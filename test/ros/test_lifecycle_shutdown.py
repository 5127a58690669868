"""The lifecycle node's shutdown transition ends the process, as nav2's lifecycle nodes do."""

from __future__ import annotations

import os

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from ros_util import Spinner, node_process, wait_for

pytestmark = pytest.mark.ros


def _call(client, request, what: str, timeout: float = 20.0):
    future = client.call_async(request)
    wait_for(future.done, timeout, what)
    return future.result()


@pytest.mark.parametrize(
    "path",
    [
        [Transition.TRANSITION_UNCONFIGURED_SHUTDOWN],
        [Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_ACTIVE_SHUTDOWN],
    ],
    ids=["from_unconfigured", "from_active"],
)
def test_shutdown_ends_the_process_cleanly(tmp_path, path):
    ns = f"/shut_{os.getpid()}_{len(path)}"
    log = tmp_path / "node.log"
    proc = node_process(
        ["--lifecycle", "--ros-args", "-r", f"__ns:={ns}", "-p", "map_file:=designed", "-p", f"state_dir:={tmp_path}"], log=log
    )
    spinner = Spinner()
    try:
        node = spinner.node("shutdown_client")
        change = node.create_client(ChangeState, f"{ns}/estimator/change_state")
        assert change.wait_for_service(timeout_sec=30.0), "change_state of the lifecycle node"
        for tid in path:
            assert _call(change, ChangeState.Request(transition=Transition(id=tid)), f"transition {tid}").success, log.read_text()
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        spinner.close()
    text = log.read_text()
    assert rc == 0, text
    assert "shut down: the process ends" in text and "Traceback" not in text, text
