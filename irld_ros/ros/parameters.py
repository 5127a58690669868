"""ROS parameters of the estimator node, generated from the two settings dataclasses.

Every field of :class:`EstimatorConfig` and :class:`NodeSettings` becomes a parameter of
the same name whose ``ParameterDescriptor`` carries the field's help text, its range
(``FloatingPointRange`` / ``IntegerRange``), the allowed choices and ``read_only`` where
a change needs a restart.  Values are validated by the very checks the CLI uses, so a
bad value is refused with the same one-sentence reason.
"""

from __future__ import annotations

import sys
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.config import EstimatorConfig, check_field
from ..core.errors import ParameterError
from ..core.estimators import make_estimator
from ..node.settings import CONFIG_NAMES, SETTING_NAMES, NodeSettings, check_setting, parameter_info

INT_MAX = sys.maxsize


def descriptor(name: str) -> ParameterDescriptor:
    """The ParameterDescriptor of one parameter, from the dataclass metadata."""
    meta = parameter_info(name)
    default = meta["default"]
    text = meta["help"]
    if meta.get("unit"):
        text += f" [{meta['unit']}]"
    d = ParameterDescriptor(name=name, description=text, read_only=bool(meta["read_only"]))
    if meta.get("choices"):
        d.additional_constraints = "one of: " + ", ".join(meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if isinstance(default, bool) or isinstance(default, str):
        return d
    if isinstance(default, int):
        d.type = ParameterType.PARAMETER_INTEGER
        d.integer_range = [
            IntegerRange(from_value=int(lo if lo is not None else -INT_MAX), to_value=int(hi if hi is not None else INT_MAX), step=0)
        ]
    else:
        # Doubles accept integer overrides (`-p beta:=5`); the callback converts them.
        d.dynamic_typing = True
        if lo is not None or hi is not None:
            d.floating_point_range = [
                FloatingPointRange(
                    from_value=float(lo if lo is not None else -1e300), to_value=float(hi if hi is not None else 1e300), step=0.0
                )
            ]
        if meta.get("open_lo") or meta.get("open_hi"):
            d.additional_constraints = f"{'>' if meta.get('open_lo') else '>='} {lo:g}" + (
                f" and {'<' if meta.get('open_hi') else '<='} {hi:g}" if hi is not None else ""
            )
    return d


def declare_all(node: Node) -> None:
    """Declare every parameter with its default and descriptor (overrides applied)."""
    for name in CONFIG_NAMES + SETTING_NAMES:
        node.declare_parameter(name, parameter_info(name)["default"], descriptor(name))


def coerce(name: str, value: Any) -> Any:
    """A parameter value as the dataclass field's type (an integer given for a double)."""
    default = parameter_info(name)["default"]
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def check_value(name: str, value: Any) -> None:
    """Validate one parameter value; raise ParameterError with the reason."""
    value = coerce(name, value)
    if name in CONFIG_NAMES:
        check_field(name, value)
        if name == "method":
            make_estimator(value)  # raises if the method is not available (neural without torch)
    elif name in SETTING_NAMES:
        check_setting(name, value)
    else:
        raise ParameterError(f"unknown parameter {name!r} of the estimator node")


def read_settings(node: Node) -> tuple[EstimatorConfig, NodeSettings]:
    """The node's current parameters as validated (config, settings)."""
    cfg = {n: coerce(n, node.get_parameter(n).value) for n in CONFIG_NAMES}
    st = {n: coerce(n, node.get_parameter(n).value) for n in SETTING_NAMES}
    for name, value in list(cfg.items()) + list(st.items()):
        check_value(name, value)
    return EstimatorConfig(**cfg).validate(), NodeSettings(**st).validate()


def validate_parameters(params: list[Parameter]) -> str | None:
    """None if every parameter is acceptable, else the reason for the first that is not."""
    for p in params:
        if p.name not in CONFIG_NAMES and p.name not in SETTING_NAMES:
            continue  # rclpy's own parameters (use_sim_time, ...)
        if p.type_ == Parameter.Type.NOT_SET:
            return f"parameter {p.name} cannot be undeclared"
        try:
            check_value(p.name, p.value)
        except ParameterError as exc:
            return str(exc)
    return None


def on_set_parameters(params: list[Parameter]) -> SetParametersResult:
    """The nodes' on-set-parameters callback: refuse a bad value with the reason."""
    reason = validate_parameters(params)
    return SetParametersResult(successful=reason is None, reason=reason or "")
