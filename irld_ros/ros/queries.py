"""The services a planner calls: ``~/get_capability``, ``~/evaluate_path``, ``~/get_capability_map``.

Only the wiring: each callback takes the map, its geometry and the estimate under the
controller's lock, answers with :mod:`irld_ros.node.queries` (or the capability grid, for
``GetMap``) outside it, and writes the response.  A query the node cannot answer as asked
(no map yet, another frame, a point off the map, an empty path, NaN) gets ``success:
false`` and one sentence in ``message``; no request ends the node.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from nav_msgs.srv import GetMap
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node

from irld_msgs.srv import EvaluatePath, GetCapability

from .. import interfaces as I
from ..core.errors import IRLDError
from ..core.estimators import Estimate
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..node.capability import capability_grid
from ..node.controller import EstimatorController
from ..node.queries import capability_at, evaluate_path
from . import convert

View = tuple[TileMap, GridGeometry, Estimate | None, int, int | None]
"""What a query reads: the map, its geometry, the estimate (None before the first), the
estimate's stamp and the map's load time (ns)."""


class QueryServices:
    """The three query services of one node around its controller."""

    def __init__(self, node: Node, controller: EstimatorController, group: CallbackGroup | None = None) -> None:
        self.node, self.controller = node, controller
        qos = convert.rclpy_qos(I.SERVICE_QOS)
        self._services = [
            node.create_service(GetCapability, I.SERVICE_GET_CAPABILITY[0], self._get_capability, qos_profile=qos, callback_group=group),
            node.create_service(EvaluatePath, I.SERVICE_EVALUATE_PATH[0], self._evaluate_path, qos_profile=qos, callback_group=group),
            node.create_service(GetMap, I.SERVICE_GET_CAPABILITY_MAP[0], self._get_map, qos_profile=qos, callback_group=group),
        ]

    def close(self) -> None:
        """Destroy the services."""
        for srv in self._services:
            self.node.destroy_service(srv)

    def _view(self) -> View:
        """The map, geometry and estimate, read under the lock.

        Raises:
            IRLDError: the node has no map yet, or is not active.
        """
        c = self.controller
        with c.lock:
            tile_map, geometry, current = c.ingest.tile_map, c.ingest.geometry, c.current
            if not c.active:
                raise IRLDError("the node is not active: activate it to answer queries")
            if tile_map is None or geometry is None:
                raise IRLDError("the node has no map yet: set map_file or publish map and goal")
            return tile_map, geometry, current.estimate, current.stamp_ns, c.map_load_time_ns

    def _answer(self, response: Any, fill: Callable[[View], str]) -> Any:
        """Fill ``response`` by ``fill(view)`` (its message); a refused query says why."""
        try:
            response.message = fill(self._view())
            response.success = True
        except IRLDError as exc:
            response.success, response.message = False, str(exc)
        except Exception as exc:  # noqa: BLE001 - a query never ends the node
            self.node.get_logger().error(f"a query failed: {exc!r}")
            response.success, response.message = False, f"the query failed: {exc}"
        return response

    def _get_capability(self, request: GetCapability.Request, response: GetCapability.Response) -> GetCapability.Response:
        def fill(view: View) -> str:
            tile_map, geometry, estimate, _, _ = view
            points = np.array([(p.x, p.y) for p in request.points], dtype=np.float64).reshape(-1, 2)
            answer = capability_at(
                tile_map,
                geometry,
                estimate,
                frame_id=request.header.frame_id,
                points=points if len(points) else None,
                cell_x=list(request.cell_x),
                cell_y=list(request.cell_y),
            )
            response.value, response.std = answer.value, answer.std
            response.tile_type, response.known = answer.tile_type, answer.known
            response.cell_x, response.cell_y = answer.cell_x, answer.cell_y
            unknown = len(answer.known) - sum(answer.known)
            return "no estimate yet" if estimate is None else f"{len(answer.known)} cells, {unknown} unknown"

        return self._answer(response, fill)

    def _evaluate_path(self, request: EvaluatePath.Request, response: EvaluatePath.Response) -> EvaluatePath.Response:
        def fill(view: View) -> str:
            tile_map, geometry, estimate, _, _ = view
            points = np.array([(p.pose.position.x, p.pose.position.y) for p in request.path.poses], dtype=np.float64).reshape(-1, 2)
            answer = evaluate_path(tile_map, geometry, estimate, frame_id=request.path.header.frame_id, points=points)
            response.step_probability, response.step_known = answer.step_probability, answer.step_known
            response.step_action, response.cell_x, response.cell_y = answer.step_action, answer.cell_x, answer.cell_y
            response.completion_probability, response.expected_steps = answer.completion_probability, answer.expected_steps
            response.known = answer.known
            n = len(answer.step_known)
            if estimate is None:
                return f"{n} steps, no estimate yet: unknown"
            if not answer.known:
                return f"{n} steps, {n - sum(answer.step_known)} of them over terrain the estimate does not identify: unknown"
            return f"{n} steps, completion probability {answer.completion_probability:.3g}"

        return self._answer(response, fill)

    def _get_map(self, request: GetMap.Request, response: GetMap.Response) -> GetMap.Response:
        try:
            tile_map, geometry, estimate, stamp_ns, load_ns = self._view()
        except IRLDError as exc:
            self.node.get_logger().warning(f"{I.SERVICE_GET_CAPABILITY_MAP[0]}: {exc}")
            return response  # GetMap has no error field: an empty map, as map_server answers before it has one
        stamp = convert.ns_to_stamp(stamp_ns) if estimate is not None else self.node.get_clock().now().to_msg()
        load = convert.ns_to_stamp(load_ns) if load_ns is not None else None
        response.map = convert.capability_msg(capability_grid(tile_map, estimate), geometry, stamp, map_load_time=load)
        return response
