"""``irld-ros replay`` into a fresh estimator node over Fast DDS: nothing lost, and what is lost is counted.

The node (``irld-ros estimator``'s executable) and the replay run as subprocesses, as a
user runs them in two shells; the replay gets no waiting flags, so its defaults are
what is tested.  The sample bag ``bags/designed.mcap`` holds 800 poses, 800 actions and
100 episode commands over 498 s of bag time: 750 transitions in 50 episodes.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from ros_util import REPLAY_ONLY, Listener, Spinner, node_process, started_node, wait_for

from irld_ros.ros.delivery import ReplayStats, TopicDelivery

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "bags" / "designed.mcap"
SENT = {"pose": 800, "action": 800, "episode": 100}
TRANSITIONS = 750


@pytest.fixture
def spinner():
    s = Spinner()
    yield s
    s.close()


@pytest.fixture
def procs():
    running: list[subprocess.Popen] = []
    yield running
    for proc in running:
        proc.terminate()
    for proc in running:
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _node_args(tmp_path: Path, *params: str) -> list[str]:
    return ["--ros-args", *(a for p in ("map_file:=designed", f"state_dir:={tmp_path / 'state'}", *params) for a in ("-p", p))]


def _replay(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``irld-ros replay ARGS`` (only the replay subcommand registered)."""
    cmd = [sys.executable, "-c", REPLAY_ONLY, "replay", *args]
    return subprocess.run(cmd, env=dict(os.environ), capture_output=True, text=True, timeout=timeout, check=False)


def _received(listener: Listener) -> dict[str, int]:
    diag = listener.diag()
    return {kind: int(diag.get(f"received.{kind}", 0)) for kind in SENT}


def _settled(listener: Listener) -> dict[str, int]:
    """The node's received counts once two fresh statuses agree."""
    last: list[dict[str, int]] = []

    def settled() -> dict[str, int] | None:
        listener.fresh_diag()
        last.append(_received(listener))
        return last[-1] if len(last) > 1 and last[-1] == last[-2] else None

    return wait_for(settled, 30, "the node's received counts to settle", interval=0, detail=lambda: last[-2:])


def _delivered_column(stdout: str) -> dict[str, str]:
    """The replay's table: topic -> its 'delivered' column."""
    out = {}
    for line in stdout.splitlines():
        m = re.match(r"\s+(/\S+)\s+(\d+)\s+(.*)$", line)
        if m:
            out[m.group(1)] = f"{m.group(2)} sent, {m.group(3)}"
    return out


@pytest.mark.slow
@pytest.mark.parametrize("rate", ["50", "100"])
def test_replay_into_a_fresh_node_delivers_every_transition(spinner, procs, tmp_path, rate):
    listener = Listener(spinner.node(f"replay_rate_{rate}_client"))
    started_node(_node_args(tmp_path), listener, procs, log=tmp_path / "node.log")
    result = _replay(str(SAMPLE), "--rate", rate, "--quiet")
    assert result.returncode == 0, result.stderr
    assert "no subscriber" not in result.stderr
    table = _delivered_column(result.stdout)
    for kind, n in SENT.items():
        assert table[f"/human/{kind}"] == f"{n} sent, {n} to /estimator", result.stdout
    assert "/estimator took every message sent on its topics" in result.stdout
    wait_for(
        lambda: listener.diag().get("accepted_transitions") == str(TRANSITIONS),
        30,
        f"{TRANSITIONS} accepted transitions",
        detail=listener.diag,
    )
    diag = listener.diag()
    assert _received(listener) == SENT and diag["episodes"] == "50"
    assert [k for k, v in diag.items() if k.startswith("rejected.") and v != "0"] == []


@pytest.mark.slow
def test_replay_as_fast_as_possible_delivers_all_or_says_how_many_did_not(spinner, procs, tmp_path):
    listener = Listener(spinner.node("replay_inf_client"))
    started_node(_node_args(tmp_path), listener, procs, log=tmp_path / "node.log")
    result = _replay(str(SAMPLE), "--rate", "inf", "--quiet")
    assert result.returncode == 0, result.stderr
    missing = sum(SENT.values()) - sum(_settled(listener).values())
    if missing == 0:
        assert "/estimator took every message sent on its topics" in result.stdout, result.stdout
        assert listener.diag()["accepted_transitions"] == str(TRANSITIONS)
    else:
        assert f"{missing} messages were not delivered" in result.stdout, (result.stdout, _received(listener))


@pytest.mark.slow
def test_a_forced_loss_is_counted_by_the_replay_and_seen_by_the_node(spinner, procs, tmp_path):
    """A pose reader of depth 5 and no message rate limit: most poses are replaced in the
    reader before the node takes them.  The replay says exactly how many the node did not
    take (its received.* counts), and the node's sequence-gap counter sees the loss
    (not all of it: samples lost before the first one taken leave no gap)."""
    listener = Listener(spinner.node("replay_loss_client"))
    depth = "qos_overrides./human/pose.subscription.depth:=5"
    started_node(_node_args(tmp_path, depth), listener, procs, log=tmp_path / "node.log")
    result = _replay(str(SAMPLE), "--rate", "inf", "--max-message-rate", "inf", "--quiet")
    assert result.returncode == 0, result.stderr
    received = _settled(listener)
    assert listener.diag()["queue.depth.pose"] == "keep_last 5"
    missing = sum(SENT.values()) - sum(received.values())
    assert received["pose"] < SENT["pose"]
    assert f"{missing} messages were not delivered" in result.stdout, (result.stdout, received)
    assert f"{SENT['pose'] - received['pose']} of 800 on /human/pose to /estimator" in result.stdout
    gaps = int(listener.diag()["lost.pose.sequence_gaps"])
    assert 0 < gaps <= SENT["pose"] - received["pose"]


@pytest.mark.slow
def test_replay_with_clock_into_a_sim_time_node_rejects_no_sample(spinner, procs, tmp_path):
    """The node compares each stamp with its clock as of the newest /clock it received, so a
    sample taken after a pause is not compared with a stale clock.  At 100x a /clock
    message advances the bag time by up to 1 s, max_future's default, so a stale clock
    shows.  The node's diagnostics run on the bag's clock, which stands still once the replay
    has ended while the last samples may still wait out the reorder window (real time): the
    test then moves the clock on, as a player that keeps its clock running does.  Its subject
    is the stamp check, not delivery skew between topics, so the reorder window is wide
    enough for a loaded machine (at 0.2 s one action in 800 once came before an episode
    command whose pose arrived after the window)."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    client = spinner.node("replay_clock_client")
    listener = Listener(client)
    clock = client.create_publisher(Clock, "/clock", 10)
    log = tmp_path / "node.log"
    procs.append(node_process(_node_args(tmp_path, "use_sim_time:=true", "diagnostics_period:=10.0", "reorder_window:=2.0"), log=log))
    result = _replay(str(SAMPLE), "--rate", "100", "--clock", "--quiet")
    assert result.returncode == 0, result.stderr
    assert "no subscriber" not in result.stderr
    assert "/estimator took every message sent on its topics" in result.stdout, result.stdout
    after = [2_000_000_000]  # s: long after the bag (2023) ends

    def accepted_all() -> dict | bool:
        after[0] += 20  # two diagnostics periods of the bag's clock each poll
        clock.publish(Clock(clock=Time(sec=after[0])))
        return listener.diag().get("accepted_transitions") == str(TRANSITIONS) and listener.diag()

    diag = wait_for(accepted_all, 30, "750 transitions", detail=listener.diag)
    assert diag.get("rejected.stamp_in_future", "0") == "0", diag


def test_replay_without_a_subscriber_says_so_in_one_line_and_goes_on():
    result = _replay(
        str(SAMPLE),
        "--topics",
        "human/episode",
        "--remap",
        "/human/episode:=/nobody/listens",
        "--rate",
        "inf",
        "--wait-for-subscribers",
        "0.5",
    )
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if "no subscriber" in line]
    assert lines == ["[replay] no subscriber on /nobody/listens after 0.5 s; publishing anyway (what they miss is lost)"], result.stderr
    assert _delivered_column(result.stdout) == {"/nobody/listens": "100 sent, ? (0 subscribers)"}
    assert "delivery not counted: no subscriber reported" in result.stdout


def test_a_message_rate_limit_of_zero_is_one_sentence():
    result = _replay(str(SAMPLE), "--max-message-rate", "0", timeout=60)
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0
    assert "message rate limit must be > 0" in result.stderr


def test_the_report_names_each_topic_and_what_was_not_delivered():
    stats = ReplayStats(messages=901)
    stats.sent.update({"/human/pose": 800, "/human/episode": 100, "/map": 1})
    stats.subscribers = {"/human/pose": ["/estimator"], "/human/episode": ["/estimator"], "/map": ["/rviz", "/recorder"]}
    stats.acked = {"/map": True}
    stats.counted = True
    stats.deliveries = [TopicDelivery("/human/episode", "/estimator", 100, 100), TopicDelivery("/human/pose", "/estimator", 800, 763)]
    assert stats.table() == [
        "  topic             sent  delivered",
        "  /human/episode     100  100 to /estimator",
        "  /human/pose        800  763 to /estimator",
        "  /map                 1  ? (2 subscribers, all acknowledged)",
    ]
    assert stats.missing == 37
    assert stats.verdict().startswith("37 messages were not delivered: 37 of 800 on /human/pose to /estimator")
    stats.deliveries[1].delivered = 800
    assert stats.verdict().startswith("/estimator took every message sent on its topics")
