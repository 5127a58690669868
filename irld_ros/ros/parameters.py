"""ROS parameters of the estimator node, generated from the two settings dataclasses.

Every field of :class:`EstimatorConfig` and :class:`NodeSettings` becomes a parameter of
the same name whose ``ParameterDescriptor`` carries the field's help text, its type (the
default's: bool, integer, double or string, fixed), its range (``FloatingPointRange`` /
``IntegerRange``), the allowed choices and ``read_only`` where a change needs a restart.
Values are validated by the very checks the CLI uses, so a bad value is refused with the
same one-sentence reason.

Types stay as declared.  An integer given for a double is converted, never turns the
parameter into an integer one: at start-up (``-p beta:=5``, a params file) the override
is converted and checked before the parameter is declared, so a bad start-up value ends
in the project's own sentence (:class:`ParameterError`), not rclpy's; at run time
(``ros2 param set /estimator beta 4``) a pre-set callback converts it, so ``ros2 param
get`` answers "Double value is: 4.0".  A number sent as a string for a double (what
``ros2 param load`` sends for ``1e-10`` from the node's own dump) is taken as the double.
"""

from __future__ import annotations

import sys
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos_overriding_options import InvalidQosOverridesError

from ..core.bounds import MAX_ECHO_CHARS, short_repr
from ..core.config import EstimatorConfig, check_field
from ..core.errors import IRLDError, ParameterError
from ..core.estimators import make_estimator
from ..node.settings import CONFIG_NAMES, SETTING_NAMES, NodeSettings, applies, check_setting, parameter_info

INT_MAX = sys.maxsize
DOUBLE_MAX = 1e300


def parameter_type(default: Any) -> int:
    """The ``ParameterType`` of a parameter, from its default."""
    if isinstance(default, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(default, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(default, float):
        return ParameterType.PARAMETER_DOUBLE
    return ParameterType.PARAMETER_STRING


def descriptor(name: str) -> ParameterDescriptor:
    """The ParameterDescriptor of one parameter, from the dataclass metadata."""
    meta = parameter_info(name)
    default = meta["default"]
    text = meta["help"]
    if meta.get("unit"):
        text += f" [{meta['unit']}]"
    text += f"; a change applies {meta['applies']}"
    d = ParameterDescriptor(name=name, description=text, type=parameter_type(default), read_only=is_read_only(name))
    if meta.get("choices"):
        d.additional_constraints = "one of: " + ", ".join(meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if d.type == ParameterType.PARAMETER_INTEGER:
        d.integer_range = [
            IntegerRange(from_value=int(lo if lo is not None else -INT_MAX), to_value=int(hi if hi is not None else INT_MAX), step=0)
        ]
    elif d.type == ParameterType.PARAMETER_DOUBLE:
        if lo is not None or hi is not None:
            d.floating_point_range = [
                FloatingPointRange(
                    from_value=float(lo if lo is not None else -DOUBLE_MAX),
                    to_value=float(hi if hi is not None else DOUBLE_MAX),
                    step=0.0,
                )
            ]
        if meta.get("open_lo") or meta.get("open_hi"):
            d.additional_constraints = f"{'>' if meta.get('open_lo') else '>='} {lo:g}" + (
                f" and {'<' if meta.get('open_hi') else '<='} {hi:g}" if hi is not None else ""
            )
        d.additional_constraints += ("; " if d.additional_constraints else "") + "an integer is taken as a double"
    return d


def is_read_only(name: str) -> bool:
    """Whether a change of ``name`` needs a restart (declared read-only)."""
    return bool(parameter_info(name)["read_only"])


def parameter_override(node: Node, name: str) -> Parameter | None:
    """The start-up value of ``name`` (``-p name:=value`` or a params file), or None.

    rclpy keeps a node's overrides in ``Node._parameter_overrides`` (a dict name ->
    Parameter, filled in ``Node.__init__`` from the ROS arguments and params files); it
    has no public accessor, so this is the one place that reads it.
    """
    return getattr(node, "_parameter_overrides", {}).get(name)


QOS_OVERRIDES_PREFIX = "qos_overrides."


def unmatched_qos_overrides(node: Node) -> list[str]:
    """One sentence per start-up ``qos_overrides.<topic>.<entity>.<policy>`` value whose topic
    and entity (``subscription`` / ``publisher``) is none of ``node``'s: rclpy applies an
    override only under the topic's full name after remapping and namespacing, and ignores
    any other in silence."""
    entities = {
        "subscription": {s.topic_name for s in node.subscriptions},
        "publisher": {p.topic_name for p in node.publishers},
    }
    out = []
    for key in sorted(getattr(node, "_parameter_overrides", {})):
        if not key.startswith(QOS_OVERRIDES_PREFIX):
            continue
        parts = key[len(QOS_OVERRIDES_PREFIX) :].rsplit(".", 2)
        if len(parts) != 3:
            out.append(f"QoS override {key!r} is not of the form qos_overrides.<topic>.<subscription|publisher>.<policy>; it is ignored")
            continue
        topic, entity, _ = parts
        known = entities.get(entity)
        if known is not None and topic not in known:
            out.append(
                f"QoS override {key!r} matches no {entity} of this node, so it is ignored: the {entity}s are on "
                f"{', '.join(sorted(known)) or 'no topic'} (an override is keyed by the topic's full name after remapping and namespacing)"
            )
    return out


def declare_all(node: Node, *, refused: dict[str, str] | None = None) -> None:
    """Declare every parameter with its type, default and descriptor, start-up values applied.

    A start-up value is converted to the declared type (an integer for a double) and
    validated first, so a bad one raises :class:`ParameterError` naming the value.  With
    ``refused`` (the lifecycle node, whose configure reports it) a bad start-up value is
    not raised: the parameter is declared with its default and ``refused[name]`` holds the
    reason.  Also registers the pre-set callback that converts values set for doubles at
    run time (:func:`as_declared_types`).

    Raises:
        ParameterError: a start-up value of the wrong type or out of range (without ``refused``).
    """
    for name in CONFIG_NAMES + SETTING_NAMES:
        override = parameter_override(node, name)
        if override is None:
            node.declare_parameter(name, parameter_info(name)["default"], descriptor(name))
            continue
        value = coerce(name, override.value)
        try:
            check_value(name, value)
        except ParameterError as exc:
            if refused is None:
                raise
            refused[name] = str(exc)
            value = parameter_info(name)["default"]
        node.declare_parameter(name, value, descriptor(name), ignore_override=True)
    node.add_pre_set_parameters_callback(as_declared_types)


def coerce(name: str, value: Any) -> Any:
    """A parameter value as the dataclass field's type: an integer given for a double, or
    a number written as a string for a double.

    The string case is how ``ros2 param load`` and ``ros2 param set`` send a double whose
    Python ``str`` has no decimal point (``1e-10``, as a dump of ``vi_tol`` holds it):
    rclpy's ``get_parameter_value`` re-reads ``str(value)`` as YAML 1.1, which takes
    ``1e-10`` for a string.
    """
    default = parameter_info(name)["default"]
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(default, float) and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def as_declared_types(params: list[Parameter]) -> list[Parameter]:
    """Pre-set callback: an integer or a number string set for one of our double parameters
    becomes a double (:func:`coerce`).

    Other values pass unchanged (a wrong type is then refused by rclpy with the expected
    type, or by :func:`on_set_parameters` with the reason).
    """
    out = []
    for p in params:
        if (p.name in CONFIG_NAMES or p.name in SETTING_NAMES) and p.type_ in (Parameter.Type.INTEGER, Parameter.Type.STRING):
            value = coerce(p.name, p.value)
            if isinstance(value, float):
                p = Parameter(p.name, Parameter.Type.DOUBLE, value)
        out.append(p)
    return out


def check_value(name: str, value: Any) -> None:
    """Validate one parameter value; raise ParameterError with the reason, whose echo of the
    value is bounded (:func:`~irld_ros.core.bounds.short_repr`)."""
    try:
        _check_value(name, value)
    except ParameterError as exc:
        echo = repr(coerce(name, value))
        if len(echo) > MAX_ECHO_CHARS:
            raise ParameterError(str(exc).replace(echo, short_repr(coerce(name, value)))) from None
        raise


def _check_value(name: str, value: Any) -> None:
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
            continue  # rclpy's own parameters (use_sim_time, qos_overrides.*)
        if p.type_ == Parameter.Type.NOT_SET:
            return f"parameter {p.name} cannot be undeclared"
        try:
            check_value(p.name, p.value)
        except ParameterError as exc:
            return str(exc)
    return None


def start_up_reason(exc: Exception) -> str | None:
    """The one-sentence reason of a bad start-up value (a parameter, a QoS override, the map
    file) that building or configuring the node raised; None for any other exception."""
    if isinstance(exc, IRLDError | ParameterException | InvalidQosOverridesError):
        return str(exc)
    if isinstance(exc, RuntimeError) and str(exc).startswith("Unexpected QoS override"):
        return f"{exc} (reliability: reliable or best_effort; history: keep_last or keep_all)"
    return None


def on_set_parameters(params: list[Parameter]) -> SetParametersResult:
    """The nodes' on-set-parameters callback: refuse a bad value with the reason."""
    reason = validate_parameters(params)
    return SetParametersResult(successful=reason is None, reason=reason or "")


def change_log(params: list[Parameter]) -> str | None:
    """The log line of accepted parameter changes, saying when each applies; None if none is ours.

    ``"parameters episode_gap=0.5 apply at once; beta=4.0 applies at the next update"``
    """
    ours = [p for p in params if p.name in CONFIG_NAMES or p.name in SETTING_NAMES]
    if not ours:
        return None
    groups: dict[str, list[str]] = {}
    for p in ours:
        groups.setdefault(applies(p.name), []).append(f"{p.name}={p.value!r}")
    parts = [f"{', '.join(items)} {'apply' if len(items) > 1 else 'applies'} {when}" for when, items in groups.items()]
    return ("parameters " if len(ours) > 1 else "parameter ") + "; ".join(parts)
