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
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import Log, ParameterType
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_util import ROOT, Spinner, wait_for

from irld_ros.node.param_docs import params_yaml
from irld_ros.ros.estimator_node import EstimatorNode
from irld_ros.ros.parameters import change_log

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
    assert node.runtime.config.beta == 4.0
    wait_for(lambda: "parameter beta=4.0 applies at the next update" in logged, 10, "the change in the node's log", detail=lambda: logged)
    result = call(client.set_parameters([Parameter("episode_gap", value=30)]), "set episode_gap 30").results[0]
    assert result.successful and node.runtime.settings.episode_gap == 30.0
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
]


@pytest.mark.parametrize(("args", "line"), BAD_START_UPS, ids=[a[1] for a, _ in BAD_START_UPS])
@pytest.mark.slow
def test_a_bad_start_up_value_ends_in_one_sentence(args, line, tmp_path):
    assert EXE.exists(), "source scripts/env.sh installs .venv/lib/irld_ros/estimator"
    run = start_up(["--ros-args", *args, "-p", f"state_dir:={tmp_path}"], tmp_path)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2, run.stdout + run.stderr
    assert len(lines) == 1 and lines[0].startswith(line), run.stderr
    assert "Traceback" not in run.stdout + run.stderr


def test_the_cli_entry_point_reports_the_same_sentence(tmp_path):
    run = start_up(["estimator", "--ros-args", "-p", "gamma:=1"], tmp_path, exe=[sys.executable, "-m", "irld_ros"])
    assert run.returncode == 2 and run.stderr.strip() == "estimator: error: gamma must be < 1, got 1.0", run.stderr


@pytest.mark.slow
def test_the_lifecycle_node_refuses_configure_on_a_missing_map_file(tmp_path):
    log = tmp_path / "node.log"
    ns = f"/lc_{os.getpid()}"
    args = ["--lifecycle", "--ros-args", "-r", f"__ns:={ns}", "-p", "map_file:=missing.yaml", "-p", f"state_dir:={tmp_path}"]
    proc = subprocess.Popen([str(EXE), *args], stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=tmp_path)
    spinner = Spinner()
    try:
        client = spinner.node("lc_client").create_client(ChangeState, f"{ns}/estimator/change_state")
        assert client.wait_for_service(timeout_sec=30.0), "change_state of the lifecycle node"
        response = call(client.call_async(ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))), "configure")
        assert response.success is False
        wait_for(lambda: "configure failed: map_file 'missing.yaml'" in log.read_text(), 10, "the reason in the node's log")
    finally:
        proc.terminate()
        rc = proc.wait(timeout=20)
        spinner.close()
    assert rc == 0 and "Traceback" not in log.read_text(), log.read_text()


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
