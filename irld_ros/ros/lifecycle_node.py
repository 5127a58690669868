"""The estimator as a lifecycle (managed) node, for stacks driven by a lifecycle manager.

``ros2 run irld_ros estimator --lifecycle`` (or ``irld-ros estimator --lifecycle``).
Parameters are declared in the constructor (unconfigured); the transitions do, as
nav2's lifecycle nodes do:

- configure: validate the parameters, load the map, open the state directory, restore
  transitions and the last estimate, create topics, services and timers (FAILURE with
  the reason logged if a parameter, a start-up value included, or the map file is bad:
  the process stays up for a corrected value and another configure); nothing is
  published yet;
- activate: accept input and run updates; publish the latest estimate and diagnostics;
- deactivate: publish one last diagnostics status (``lifecycle_state`` inactive), then
  refuse input (counted as ``rejected.node_inactive``), updates and ``~/reset``, and
  publish nothing (``~/save`` still writes the state);
- cleanup / shutdown: stop the worker, close the log, destroy the entities; shutdown
  then ends the process (exit code 0).

Every transition is logged.
"""

from __future__ import annotations

import rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter

from . import parameters as P
from .runtime import EstimatorRuntime

SHUTDOWN_DELAY_S = 0.2
"""Time between the shutdown transition and the end of the process: its answer goes out first."""


class LifecycleEstimatorNode(LifecycleNode):
    """Managed variant of :class:`irld_ros.ros.estimator_node.EstimatorNode`."""

    def __init__(self, node_name: str = "estimator", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.refused: dict[str, str] = {}
        """Start-up values refused at declaration (name -> reason): configure fails while any is left."""
        P.declare_all(self, refused=self.refused)
        self.runtime: EstimatorRuntime | None = None
        self.add_on_set_parameters_callback(P.on_set_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        for p in params:
            self.refused.pop(p.name, None)  # set to a valid value since
        line = P.change_log(params)
        if self.runtime is not None and line is not None:
            self.runtime.apply(*P.read_settings(self))
            self.get_logger().info(line)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Validate parameters, load the map, restore state, create the entities (inactive)."""
        self.get_logger().info("configuring")
        if self.refused:
            reasons = "; ".join(self.refused.values())
            fix = (
                "restart the node with a valid value"
                if any(P.is_read_only(n) for n in self.refused)
                else "set a valid value, then configure again"
            )
            self.get_logger().error(f"configure failed: {reasons} ({fix})")
            return TransitionCallbackReturn.FAILURE
        try:
            config, settings = P.read_settings(self)
            runtime = EstimatorRuntime(self, config, settings, active=False)
        except Exception as exc:
            reason = P.start_up_reason(exc)  # StateDirError: state_dir refused or locked
            if reason is None:
                raise
            self.get_logger().error(f"configure failed: {reason}")
            return TransitionCallbackReturn.FAILURE
        if runtime.map_error:
            self.get_logger().error(f"configure failed: {runtime.map_error}")
            runtime.close()
            return TransitionCallbackReturn.FAILURE
        self.runtime = runtime
        self.get_logger().info("configured (inactive: input refused, nothing published until activated)")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Accept input and updates; publish the latest estimate."""
        assert self.runtime is not None
        self.runtime.activate()
        self.get_logger().info("activated: accepting input, publishing the estimate")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Refuse input and updates; stop publishing."""
        if self.runtime is not None:
            self.runtime.deactivate()
        self.get_logger().info("deactivated: input refused, nothing published")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything configure created."""
        self._release()
        self.get_logger().info("cleaned up: unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything, then end the process (as nav2's nodes do) once the transition's
        answer is on its way."""
        self._release()
        self.get_logger().info("shut down: the process ends")
        self._end_timer = self.create_timer(SHUTDOWN_DELAY_S, self._end_process)
        return TransitionCallbackReturn.SUCCESS

    def _end_process(self) -> None:
        self.destroy_timer(self._end_timer)
        rclpy.try_shutdown(context=self.context)  # the executor stops spinning; main exits 0

    def _release(self) -> None:
        if self.runtime is not None:
            self.runtime.close()
            self.runtime = None

    def destroy_node(self) -> None:
        """Close the runtime before the node's entities go."""
        self._release()
        super().destroy_node()
