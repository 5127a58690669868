"""The node's parameters as ``ros2 param`` sees them, and its start-up errors.

Types: a double stays a double when an integer is set for it (at start-up and at run
time, through the rcl_interfaces services ``ros2 param`` calls).  Start-up: every bad
value ends the process with exit code 2 and one line on stderr in the project's words.
Params files: ``config/estimator.yaml`` (key ``/**``) applies under any name and namespace.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
import yaml
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import Log, ParameterType
from rclpy.context import Context
from rclpy.parameter import Parameter, parameter_dict_from_yaml_file, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from ros_util import ROOT, Spinner, call_trigger, wait_for

from irld_ros.node.param_docs import params_yaml
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.parameters import change_log, unmatched_qos_overrides

pytestmark = pytest.mark.ros

EXE = ROOT / ".venv" / "lib" / "irld_ros" / "estimator"


def call(future, what: str, timeout: float = 10.0):
    """The result of a parameter-client future, waited for with a timeout."""
    wait_for(future.done, timeout, what)
    return future.result()


@pytest.fixture(scope="module")
def remote(tmp_path_factory):
    """A plain node started with an integer for a double (``beta:=5``), and a parameter client."""
    spinner = Spinner()
    overrides = [Parameter("beta", value=5), Parameter("state_dir", value=str(tmp_path_factory.mktemp("state")))]
    node = spinner.add(EstimatorNode("typed", context=spinner.context, parameter_overrides=overrides))
    probe = spinner.node("param_client")
    client = AsyncParameterClient(probe, "/typed")
    assert client.wait_for_services(timeout_sec=10.0), "parameter services of /typed"
    logged: list[str] = []
    probe.create_subscription(Log, "/rosout", lambda m: logged.append(m.msg) if m.name == "typed" else None, 100)
    yield node, client, logged
    spinner.close()


def get(client: AsyncParameterClient, name: str):
    """(type, value) of a parameter as ``ros2 param get`` reads it."""
    value = call(client.get_parameters([name]), f"get {name}").values[0]
    return value.type, {ParameterType.PARAMETER_DOUBLE: value.double_value, ParameterType.PARAMETER_INTEGER: value.integer_value}.get(
        value.type
    )


def test_an_integer_start_up_value_of_a_double_stays_a_double(remote):
    _, client, _ = remote
    assert get(client, "beta") == (ParameterType.PARAMETER_DOUBLE, 5.0)
    described = call(client.describe_parameters(["beta", "max_iter"]), "describe").descriptors
    assert [d.type for d in described] == [ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER]
    assert not described[0].dynamic_typing and "applies at the next update" in described[0].description


def test_setting_an_integer_for_a_double_converts_it(remote):
    node, client, logged = remote
    result = call(client.set_parameters([Parameter("beta", value=4)]), "set beta 4").results[0]
    assert result.successful, result.reason
    assert get(client, "beta") == (ParameterType.PARAMETER_DOUBLE, 4.0)  # ros2 param get: "Double value is: 4.0"
    assert node.runtime.controller.config.beta == 4.0
    wait_for(lambda: "parameter beta=4.0 applies at the next update" in logged, 10, "the change in the node's log", detail=lambda: logged)
    result = call(client.set_parameters([Parameter("episode_gap", value=30)]), "set episode_gap 30").results[0]
    assert result.successful and node.runtime.controller.settings.episode_gap == 30.0
    wait_for(lambda: "parameter episode_gap=30.0 applies at once" in logged, 10, "the change in the node's log", detail=lambda: logged)


def test_setting_a_wrong_type_is_refused_and_keeps_the_type(remote):
    _, client, _ = remote
    result = call(client.set_parameters([Parameter("max_iter", value=2.5)]), "set max_iter 2.5").results[0]
    assert not result.successful and "INTEGER" in result.reason
    result = call(client.set_parameters([Parameter("beta", value="four")]), "set beta four").results[0]
    assert not result.successful and "DOUBLE" in result.reason
    result = call(client.set_parameters([Parameter("beta", value=-1)]), "set beta -1").results[0]
    assert not result.successful and "beta" in result.reason
    assert get(client, "max_iter")[0] == ParameterType.PARAMETER_INTEGER
    assert get(client, "beta") == (ParameterType.PARAMETER_DOUBLE, 4.0)


def ros2_param_dump(client: AsyncParameterClient, node_name: str) -> str:
    """The YAML ``ros2 param dump`` writes: every parameter, dotted names nested, ``yaml.dump``ed."""
    names = sorted(call(client.list_parameters(), "list").result.names)
    values = call(client.get_parameters(names), "get all").values
    tree: dict = {}
    for name, value in zip(names, values):
        *parents, leaf = name.split(".")
        branch = tree
        for part in parents:
            branch = branch.setdefault(part, {})
        branch[leaf] = parameter_value_to_python(value)
    return yaml.dump({node_name: {"ros__parameters": tree}}, default_flow_style=False)


def test_the_nodes_own_dump_loads_back_as_ros2_param_load_reads_it(remote, tmp_path):
    """``ros2 param load`` re-reads each value's ``str`` as YAML (``1e-10`` is a string there): every parameter still loads."""
    _, client, _ = remote
    dump = tmp_path / "dump.yaml"
    dump.write_text(ros2_param_dump(client, "/typed"))
    assert "vi_tol: 1.0e-10" in dump.read_text()
    loaded = parameter_dict_from_yaml_file(str(dump))
    assert loaded["vi_tol"].value.type == ParameterType.PARAMETER_STRING  # the upstream parsing this must survive
    results = call(client.load_parameter_file(str(dump)), "load the dump").results  # what ros2 param load calls
    refused = {name: r.reason for name, r in zip(loaded, results) if not r.successful}
    assert all("read-only" in reason for reason in refused.values()), refused  # qos_overrides.*, state_dir, ...: fixed at start-up
    assert "vi_tol" not in refused and get(client, "vi_tol") == (ParameterType.PARAMETER_DOUBLE, 1e-10)


def test_the_change_log_says_when_each_parameter_applies():
    line = change_log([Parameter("episode_gap", value=0.5), Parameter("beta", value=4.0), Parameter("use_sim_time", value=True)])
    assert line == "parameters episode_gap=0.5 applies at once; beta=4.0 applies at the next update"
    assert change_log([Parameter("use_sim_time", value=True)]) is None


def start_up(args: list[str], tmp_path: Path, exe: list[str] | None = None) -> subprocess.CompletedProcess:
    """Run the node's executable with ``args``; it must end by itself (bounded)."""
    cmd = exe or [str(EXE)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=30, env=env, cwd=tmp_path)


BAD_START_UPS = [
    (["-p", "beta:=-1.0"], "estimator: error: beta must be > 0, got -1.0"),
    (["-p", "max_iter:=2.5"], "estimator: error: max_iter must be an integer, got 2.5"),
    (["-p", "method:=magic"], "estimator: error: method must be one of"),
    (["-p", "map_file:="], "estimator: error: cannot parse the ROS argument '-p map_file:='"),
    (["-p", "map_file:=missing.yaml"], "estimator: error: map_file 'missing.yaml'"),
    (["-p", "qos_overrides./human/pose.subscription.reliability:=bogus"], "estimator: error: Unexpected QoS override"),
    (["-p", "qos_overrides./human/pose.subscription.depth:=-3"], "estimator: error: Provided QoS overrides for subscription `/human/pose`"),
    (["-p", "qos_overrides./human/pose.subscription.depth:=99999999999"], "estimator: error: Provided QoS overrides for subscription"),
    (["-p", "state_dir:=~nosuchuser_irld/x"], "estimator: error: state_dir '~nosuchuser_irld/x': its home directory is not known"),
    (["-p", "map_file:=/dev/null"], "estimator: error: map_file '/dev/null': map file '/dev/null' is not a regular file"),
    (["-p", "beta:=abc"], "estimator: error: beta must be a number, got 'abc'"),
    (["-p", "max_pending:=99999999999"], "estimator: error: max_pending must be <= 1e+06, got 99999999999"),
    (["-p", "gamma:=1e400"], "estimator: error: gamma must be finite, got inf"),
    (["-p", "seed:=-99999999999999999999"], "estimator: error: seed must be an integer, got -1e+20"),
    (["-p", "occupancy_tiles:=[1,2]"], "estimator: error: occupancy_tiles must be a string, got [1, 2]"),
    (["-p", "state_dir:=/dev/null/x"], "estimator: error: state_dir '/dev/null/x' is under '/dev/null', which is a file"),
    (["-p", f"map_file:={'m' * 5000}.yaml"], "estimator: error: map_file 'mmmm"),
]


@pytest.mark.parametrize(("args", "line"), BAD_START_UPS, ids=[a[1] for a, _ in BAD_START_UPS])
@pytest.mark.slow
def test_a_bad_start_up_value_ends_in_one_sentence(args, line, tmp_path):
    assert EXE.exists(), "source scripts/env.sh installs .venv/lib/irld_ros/estimator"
    run = start_up(["--ros-args", "-p", f"state_dir:={tmp_path}", *args], tmp_path)  # args last: a bad state_dir wins
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2, run.stdout + run.stderr
    assert len(lines) == 1 and lines[0].startswith(line), run.stderr
    assert "Traceback" not in run.stdout + run.stderr


def test_the_cli_entry_point_reports_the_same_sentence(tmp_path):
    run = start_up(["estimator", "--ros-args", "-p", "gamma:=1"], tmp_path, exe=[sys.executable, "-m", "irld_ros"])
    assert run.returncode == 2 and run.stderr.strip() == "estimator: error: gamma must be < 1, got 1.0", run.stderr


LIFECYCLE_BAD_VALUES = [
    (["-p", "map_file:=missing.yaml"], "configure failed: map_file 'missing.yaml'"),
    (["-p", "gamma:=1.0"], "configure failed: gamma must be < 1, got 1.0"),
    (["-p", "beta:=-1.0"], "configure failed: beta must be > 0, got -1.0"),
    (["-p", "method:=bogus"], "configure failed: method must be one of"),
    (["-p", "qos_overrides.{ns}/human/pose.subscription.reliability:=bogus"], "configure failed: Unexpected QoS override"),
]


def lifecycle_process(args: list[str], tmp_path: Path) -> tuple[subprocess.Popen, Path, str]:
    """A lifecycle node process with ``args`` in a namespace of its own, its log file and namespace."""
    log = tmp_path / "node.log"
    ns = f"/lc_{os.getpid()}_{abs(hash(tuple(args))) % 10_000}"
    args = [a.format(ns=ns) for a in args]
    cmd = [str(EXE), "--lifecycle", "--ros-args", "-r", f"__ns:={ns}", *args, "-p", f"state_dir:={tmp_path}"]
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=tmp_path), log, ns


def transition(client, tid: int, log: Path | None = None) -> bool:
    """Ask the lifecycle node for transition ``tid``; whether it succeeded (a timeout names
    the node's log)."""
    future = client.call_async(ChangeState.Request(transition=Transition(id=tid)))
    wait_for(future.done, 60.0, f"transition {tid}", detail=(lambda: log.read_text()) if log is not None else None)
    return future.result().success


@pytest.mark.parametrize(("args", "line"), LIFECYCLE_BAD_VALUES, ids=[a[1] for a, _ in LIFECYCLE_BAD_VALUES])
@pytest.mark.slow
def test_the_lifecycle_node_fails_configure_on_a_bad_value_and_stays_up(args, line, tmp_path):
    """Under nav2's lifecycle manager a bad value is a failed configure with the reason, never a vanished process."""
    proc, log, ns = lifecycle_process(args, tmp_path)
    spinner = Spinner()
    try:
        client = spinner.node("lc_client").create_client(ChangeState, f"{ns}/estimator/change_state")
        assert client.wait_for_service(timeout_sec=30.0), f"change_state of the lifecycle node: {log.read_text()}"
        assert transition(client, Transition.TRANSITION_CONFIGURE, log) is False
        wait_for(lambda: line in log.read_text(), 10, "the reason in the node's log", detail=log.read_text)
        assert proc.poll() is None, f"the node exited: {log.read_text()}"
    finally:
        proc.terminate()
        rc = proc.wait(timeout=20)
        spinner.close()
    assert rc == 0 and "Traceback" not in log.read_text(), log.read_text()


@pytest.mark.slow
def test_a_corrected_value_lets_configure_succeed_and_reset_is_refused_while_inactive(tmp_path):
    proc, log, ns = lifecycle_process(["-p", "map_file:=designed", "-p", "gamma:=1.0"], tmp_path)
    spinner = Spinner()
    try:
        node = spinner.node("lc_fix_client")
        client = node.create_client(ChangeState, f"{ns}/estimator/change_state")
        assert client.wait_for_service(timeout_sec=30.0), f"change_state of the lifecycle node: {log.read_text()}"
        assert transition(client, Transition.TRANSITION_CONFIGURE) is False
        params = AsyncParameterClient(node, f"{ns}/estimator")
        assert params.wait_for_services(timeout_sec=10.0)
        assert call(params.set_parameters([Parameter("gamma", value=0.9)]), "set gamma").results[0].successful
        assert transition(client, Transition.TRANSITION_CONFIGURE) is True, log.read_text()
        answer = call_trigger(node, f"{ns}/estimator/reset")
        assert answer.success is False and "not active" in answer.message
        assert transition(client, Transition.TRANSITION_ACTIVATE) is True
        answer = call_trigger(node, f"{ns}/estimator/reset")
        assert answer.success is True, answer.message
    finally:
        proc.terminate()
        rc = proc.wait(timeout=20)
        spinner.close()
    assert rc == 0 and "Traceback" not in log.read_text(), log.read_text()


def test_a_qos_override_for_a_topic_the_node_does_not_have_is_reported_once(tmp_path):
    """Written for ``/human/pose`` while the node's namespace makes it ``/person9/human/pose``: said at start-up."""
    spinner = Spinner()
    try:
        logged: list[str] = []
        probe = spinner.node("qos_probe")
        probe.create_subscription(Log, "/rosout", lambda m: logged.append(m.msg) if m.name.endswith("qos_check") else None, 100)
        overrides = [
            Parameter("state_dir", value=str(tmp_path)),
            Parameter("qos_overrides./human/pose.subscription.reliability", value="reliable"),
            Parameter("qos_overrides./person9/human/action.subscription.reliability", value="reliable"),
        ]
        node = spinner.add(EstimatorNode("qos_check", namespace="/person9", context=spinner.context, parameter_overrides=overrides))
        lines = unmatched_qos_overrides(node)
        assert len(lines) == 1 and "'qos_overrides./human/pose.subscription.reliability' matches no subscription" in lines[0], lines
        assert "/person9/human/pose" in lines[0]
        wait_for(lambda: any("matches no subscription" in m for m in logged), 10, "the warning on /rosout", detail=lambda: logged)
        assert sum("matches no subscription" in m for m in logged) == 1
    finally:
        spinner.close()


def test_the_shipped_params_file_applies_under_any_namespace(tmp_path, monkeypatch):
    """config/estimator.yaml's ``/**`` key: the values reach /person1/tracker_person (any name)."""
    monkeypatch.setenv("ROS_HOME", str(tmp_path))  # the default state_dir
    changed = tmp_path / "estimator.yaml"
    changed.write_text(params_yaml().replace("beta: 5.0", "beta: 3.0").replace("episode_gap: 0.75", "episode_gap: 4"))
    for params_file, beta, name in ((ROOT / "config" / "estimator.yaml", 5.0, "tracker_person"), (changed, 3.0, "other_person")):
        context = Context()
        rclpy.init(
            args=["--ros-args", "--params-file", str(params_file)], context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0"))
        )
        try:
            node = EstimatorNode(name, namespace="/person1", context=context)
            try:
                assert node.get_fully_qualified_name() == f"/person1/{name}"
                assert node.get_parameter("beta").value == beta
                if params_file == changed:
                    gap = node.get_parameter("episode_gap")
                    assert gap.type_ == Parameter.Type.DOUBLE and gap.value == 4.0  # an integer in the file, a double here
            finally:
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)


def test_a_configure_that_fails_on_a_qos_override_leaves_the_state_dir_free(tmp_path):
    """The runtime is built up to the readers before the override fails: what it took (the state directory's lock,
    the update worker) is released, so a corrected node can use the same state_dir at once."""
    from rclpy.lifecycle import TransitionCallbackReturn

    from irld_ros.node.persistence import StateDir
    from irld_ros.ros.lifecycle_node import LifecycleEstimatorNode

    context = Context()
    key = "qos_overrides./lc_qos/human/pose.subscription.reliability"
    rclpy.init(args=["--ros-args", "-p", f"{key}:=bogus"], context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    try:
        node = LifecycleEstimatorNode(
            "estimator", namespace="/lc_qos", context=context, parameter_overrides=[Parameter("state_dir", value=str(tmp_path))]
        )
        try:
            assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
            with StateDir(tmp_path) as state:
                assert state.locked
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
