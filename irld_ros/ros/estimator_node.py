"""``ros2 run irld_ros estimator``: the online capability-estimation node.

Subscribes to the person's poses and intended actions, pairs them into transitions,
estimates the dynamics with the same ``Estimator.fit`` as the offline CLI, and publishes
the transition parameters, their uncertainty and a capability map (``docs/node.md``).

Run::

    ros2 run irld_ros estimator --ros-args -p map_file:=designed -p method:=ed
    irld-ros estimator --ros-args --params-file config/estimator.yaml -r __ns:=/person1
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

from ..core.errors import IRLDError
from . import parameters as P
from .runtime import EstimatorRuntime


class EstimatorNode(Node):
    """The estimator as a plain node: configured and active from construction."""

    def __init__(self, node_name: str = "estimator", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        P.declare_all(self)
        config, settings = P.read_settings(self)  # raises IRLDError on a bad override
        self.runtime = EstimatorRuntime(self, config, settings)
        self.add_on_set_parameters_callback(P.on_set_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        ours = [p for p in params if p.name in P.CONFIG_NAMES or p.name in P.SETTING_NAMES]
        if not ours:
            return
        config, settings = P.read_settings(self)
        self.runtime.apply(config, settings)
        self.get_logger().info("parameters " + ", ".join(f"{p.name}={p.value!r}" for p in ours) + " take effect at the next update")

    def destroy_node(self) -> None:
        """Close the runtime (worker, log) before the node's entities go."""
        runtime = getattr(self, "runtime", None)
        if runtime is not None:
            runtime.close()
        super().destroy_node()


def spin_node(make_node, args: list[str] | None) -> int:
    """Init rclpy with ``args``, build the node, spin until SIGINT / SIGTERM; exit code."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (IRLDError, ParameterException) as exc:
        if rclpy.ok():
            print(f"estimator: error: {exc}", file=sys.stderr)
            return 2
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT / SIGTERM arrived while the node was being built or a callback ran:
        # the context is gone, which is a clean shutdown, not an error
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:
                if rclpy.ok():
                    raise
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run irld_ros estimator`` (``--lifecycle`` for the managed node)."""
    argv = sys.argv if argv is None else ["estimator", *argv]
    own = remove_ros_args(args=argv)[1:]
    if own not in ([], ["--lifecycle"]):
        print(f"estimator: error: unrecognized arguments {own}; use --lifecycle and/or --ros-args ...", file=sys.stderr)
        return 2
    if own == ["--lifecycle"]:
        from .lifecycle_node import LifecycleEstimatorNode

        return spin_node(LifecycleEstimatorNode, argv)
    return spin_node(EstimatorNode, argv)


if __name__ == "__main__":
    sys.exit(main())
