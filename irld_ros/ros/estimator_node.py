"""``ros2 run irld_ros estimator``: the online capability-estimation node.

Subscribes to the person's poses and intended actions, pairs them into transitions,
estimates the dynamics with the same ``Estimator.fit`` as the offline CLI, and publishes
the transition parameters, their uncertainty and a capability map (``docs/node.md``).

Run::

    ros2 run irld_ros estimator --ros-args -p map_file:=designed -p method:=ed
    irld-ros estimator --ros-args --params-file config/estimator.yaml -r __ns:=/person1
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import re
import sys
import tempfile

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

from ..core.errors import MapError
from . import parameters as P
from .runtime import EstimatorRuntime

SPIN_POLL_S = 0.5
"""Longest wait of the executor before it checks whether rclpy was shut down: rclpy's signal
handler shuts the context down, but the wake-up of a wait in progress was seen to be lost
now and then (a lifecycle node left waiting after SIGTERM)."""
SPIN_THREADS = 3
"""Executor threads: one per callback group of the runtime (inputs, services, timers), so a
service call is answered while a burst of input is being taken."""


class EstimatorNode(Node):
    """The estimator as a plain node: configured and active from construction."""

    def __init__(self, node_name: str = "estimator", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        P.declare_all(self)
        config, settings = P.read_settings(self)  # raises IRLDError on a bad override
        self.runtime = EstimatorRuntime(self, config, settings)
        if self.runtime.map_error:  # a map_file that does not load: refuse to start
            self.runtime.close()
            raise MapError(self.runtime.map_error)
        self.add_on_set_parameters_callback(P.on_set_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        line = P.change_log(params)
        if line is None:
            return
        config, settings = P.read_settings(self)
        self.runtime.apply(config, settings)
        self.get_logger().info(line)

    def destroy_node(self) -> None:
        """Close the runtime (worker, log) before the node's entities go."""
        runtime = getattr(self, "runtime", None)
        if runtime is not None:
            runtime.close()
        super().destroy_node()


def spin_node(make_node, args: list[str] | None) -> int:
    """Init rclpy with ``args``, build the node, spin it in a multi-threaded executor until SIGINT / SIGTERM; exit code.

    A bad start-up value (a ROS argument rcl cannot parse, a parameter of the wrong type
    or out of range, a map_file that does not load, a bad QoS override) ends in one line
    ``estimator: error: <reason>`` on stderr and exit code 2, never a traceback.
    """
    try:
        with rcl_stderr_held():
            rclpy.init(args=args)
    except RCLError as exc:
        return start_up_error(ros_args_error(exc))
    node = executor = None
    try:
        node = make_node()
        executor = MultiThreadedExecutor(num_threads=SPIN_THREADS)
        executor.add_node(node)
        while rclpy.ok():  # a bounded wait: a shutdown (SIGINT / SIGTERM) is seen within SPIN_POLL_S even if no callback wakes the wait
            executor.spin_once(timeout_sec=SPIN_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        reason = P.start_up_reason(exc)
        if rclpy.ok() and reason is not None:
            return start_up_error(reason)
        if rclpy.ok():
            raise
        # SIGINT / SIGTERM arrived while the node was being built or a callback ran:
        # the context is gone, which is a clean shutdown, not an error
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)  # callbacks still running end before the node goes
        if node is not None:
            try:
                node.destroy_node()
            except Exception:
                if rclpy.ok():
                    raise
        rclpy.try_shutdown()
    return 0


def start_up_error(reason: str) -> int:
    """Print ``estimator: error: <reason>`` on stderr; the exit code 2."""
    print(f"estimator: error: {reason}", file=sys.stderr)
    return 2


@contextlib.contextmanager
def rcl_stderr_held():
    """Hold back what rcl writes to stderr in the block if the block raises ``RCLError``.

    rcl logs its own "Failed to parse global arguments" line before raising; the raised
    error says the same with the offending argument, so only that is reported.  What rcl
    writes in a block that succeeds is passed on.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        failed = False
        try:
            yield
        except RCLError:
            failed = True
            raise
        finally:
            os.dup2(saved, 2)
            if not failed:
                held.seek(0)
                text = held.read()
                if text:
                    os.write(2, text)
            os.close(saved)


def ros_args_error(exc: RCLError) -> str:
    """The reason of a failed ``rclpy.init``, as one sentence without rcl's source locations.

    ``"failed to initialize rcl: Couldn't parse parameter override rule: '-p map_file:='.
    Error: ..., at .../arguments.c:352"`` -> ``"cannot parse the ROS argument '-p map_file:='
    (write -p name:=value; an empty string is -p "name:=''")"``
    """
    what = str(exc).partition(". Error:")[0]
    for prefix in ("failed to initialize rcl: ", "Failed to parse ROS arguments: "):
        what = what.removeprefix(prefix)
    rule = re.search(r"parameter override rule: ('.*')$", what)
    if rule:
        return f"cannot parse the ROS argument {rule.group(1)} (write -p name:=value; an empty string is -p \"name:=''\")"
    return f"cannot parse the ROS arguments: {what}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run irld_ros estimator`` (``--lifecycle`` for the managed node).

    As the process's entry point (``argv`` None) it ends the process itself once the node
    is destroyed and rclpy shut down (:func:`exit_process`); a fatal signal prints the
    Python stacks of every thread on stderr (:mod:`faulthandler`).
    """
    if argv is None:
        faulthandler.enable()
        exit_process(_main(sys.argv))
    return _main(["estimator", *argv])


def exit_process(code: int) -> None:
    """Flush stdout and stderr and end the process with ``code`` at once.

    Everything the node keeps is closed by then (the log fsynced, the snapshot written, the
    node destroyed, rclpy shut down); what the interpreter would still do at exit is
    finalise rclpy's remaining handles and the executor's threads in no set order, which
    nothing here needs.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def _main(argv: list[str]) -> int:
    try:
        with rcl_stderr_held():
            own = remove_ros_args(args=argv)[1:]
    except RCLError as exc:
        return start_up_error(ros_args_error(exc))
    if own not in ([], ["--lifecycle"]):
        return start_up_error(f"unrecognized arguments {own}; use --lifecycle and/or --ros-args ...")
    if own == ["--lifecycle"]:
        from .lifecycle_node import LifecycleEstimatorNode

        return spin_node(LifecycleEstimatorNode, argv)
    return spin_node(EstimatorNode, argv)


if __name__ == "__main__":
    sys.exit(main())
