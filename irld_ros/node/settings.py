"""Node-only settings of the estimator node: one dataclass, like :class:`EstimatorConfig`.

Every field carries its help text, range and whether a change needs a restart in
``metadata``, so the node's ``ParameterDescriptor``s, ``config/estimator.yaml`` and
``docs/node.md`` are generated from (or checked against) one source.  The estimator
settings themselves (method, beta, gamma, ...) stay in
:class:`irld_ros.core.config.EstimatorConfig`; the node declares both.

This module does not import rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from ..core.config import EstimatorConfig, check_value, field_info, setting, settings_info
from ..core.errors import ParameterError
from ..core.pairing import pairing_setting


@dataclass(frozen=True)
class NodeSettings:
    """How the node buffers, pairs, triggers updates and persists (not the numerics)."""

    map_file: str = setting(
        "",
        "map YAML file (the core's grid format, a building map naming a nav2 map, or a nav2 map_server YAML, whose goal comes from the 'goal' topic: docs/maps.md) or a built-in map name (designed, random, unreachable); empty: use the 'map' OccupancyGrid and 'goal' topics",
        read_only=True,
    )
    state_dir: str = setting(
        "",
        "directory of the crash-safe transition log and estimate snapshot, locked by the node while it runs; empty: $ROS_HOME/irld_ros/<namespace>/<node name> from the fully qualified node name (ROS_HOME defaults to ~/.ros)",
        read_only=True,
    )
    frame_id: str = setting("map", "frame of poses, actions and outputs when the map comes from map_file", read_only=True)
    resolution: float = setting(
        1.0,
        "cell edge length when the map comes from a grid map_file (a building map gives its own cell_size)",
        lo=1e-6,
        read_only=True,
        unit="m",
    )
    origin_x: float = setting(
        0.0,
        "map-frame x of the grid's bottom-left corner when the map comes from a grid map_file (a building map gives its own)",
        lo=-1e9,
        hi=1e9,
        read_only=True,
        unit="m",
    )
    origin_y: float = setting(
        0.0,
        "map-frame y of the grid's bottom-left corner when the map comes from a grid map_file (a building map gives its own)",
        lo=-1e9,
        hi=1e9,
        read_only=True,
        unit="m",
    )
    occupancy_tiles: str = setting(
        "0:land,100:pit",
        "OccupancyGrid value -> tile-type name, as 'value:name,...'; a grid with any other value is rejected; the map's tile types"
        " are the names of the values its cells have, in this order; unknown cells (-1) not mapped here are outside the person's world",
        read_only=True,
    )
    goal_reward: float = setting(
        10.0,
        "reward per step in the goal cell of a map from the 'map' + 'goal' topics, or from a nav2 map_file + the 'goal' topic",
        lo=1e-9,
        hi=1e9,
    )
    grid_wrap: bool = setting(False, "a map from the 'map' topic wraps around at its edges (thesis maps do; rooms do not)", read_only=True)
    region_tiles: str = setting(
        "0:floor",
        "'regions' OccupancyGrid value -> tile-type name, as 'value:name,...' (a regions grid with any other value is rejected);"
        " once a regions message came, the 'map' topic is read as nav2 occupancy (100 wall, -1 unknown, else free) and the"
        " person grid built as for a building map (docs/maps.md)",
        read_only=True,
    )
    cell_size: float = setting(
        0.0,
        "person cell edge of a map from the 'map' + 'regions' topics (coarsened as a building map); 0 = the map's own resolution",
        lo=0.0,
        hi=1e3,
        read_only=True,
        unit="m",
    )
    update_period: float = setting(
        0.0, "seconds between periodic updates when new transitions arrived; 0 = no periodic updates", lo=0.0, hi=86400.0, unit="s"
    )
    update_every: int = setting(0, "update after this many new transitions; 0 = off", lo=0, hi=10_000_000)
    refit_when_idle: float = setting(
        5.0,
        "seconds without new transitions after a warm-started update, or after transitions no trigger fitted, before"
        " every buffered transition is fitted from scratch, as irld-ros estimate fits them (the published flags then do"
        " not depend on where a warm fit stopped); 0 = never (~/update_now always fits from scratch)",
        lo=0.0,
        hi=86400.0,
        unit="s",
    )
    update_on_episode_end: bool = setting(True, "update when an episode ends ('end' on human/episode, or a time gap)")
    max_transitions: int = setting(
        100_000,
        "bound of the transition buffer the updates fit; beyond it the oldest leave memory (counted), never the log on disk,"
        " and raising it brings them back",
        lo=1,
        hi=100_000_000,
    )
    max_pending: int = pairing_setting("max_pending")
    forgetting_factor: float = setting(
        1.0, "weight lambda^n of a transition followed by n newer ones (Transitions.weight); 1 = never forget", lo=0.5, hi=1.0
    )
    pairing_tolerance: float = pairing_setting("pairing_tolerance")
    episode_gap: float = pairing_setting("episode_gap")
    step_period: float = pairing_setting("step_period")
    pose_only: bool = pairing_setting("pose_only")
    pose_noise_std: float = setting(
        0.0,
        "standard deviation of a pose's position (m) for the observation model: > 0 = an episode's cells are hidden and"
        " fitted by EM over the poses (docs/model.md); 0 = each pose is in its nearest cell (a pose with a covariance of"
        " its own, pose_with_covariance, uses that)",
        lo=0.0,
        hi=1e3,
        unit="m",
    )
    estimate_pose_noise: bool = setting(
        True,
        "with pose_noise_std 0: where the poses show noise (consecutive poses whose nearest cells no single move joins),"
        " estimate it from them and fit by EM over the poses (docs/model.md); false = each pose is in its nearest cell",
    )
    pose_with_covariance: bool = setting(
        False,
        "human/pose is geometry_msgs/PoseWithCovarianceStamped: each pose's standard deviation is sqrt((var_x + var_y) / 2)"
        " of its covariance (pose_noise_std where that is zero) and the observation model is on",
        read_only=True,
    )
    reorder_window: float = setting(
        0.2,
        "how long a received sample or episode command waits before it joins its episode, so that an episode command"
        " published before a sample but received after it (it travels on a topic of its own) still applies first;"
        " 0 = at once",
        lo=0.0,
        hi=10.0,
        unit="s",
    )
    max_future: float = setting(
        1.0,
        "samples stamped more than this ahead of the node's clock are rejected; one stamped ahead by less waits until a"
        " sample of its topic stamped after it comes or the clock passes its stamp, so the samples before it stay in order",
        lo=0.0,
        hi=1e6,
        unit="s",
    )
    stay_speed: float = pairing_setting("stay_speed")
    diagnostics_period: float = setting(1.0, "seconds between /diagnostics messages", lo=0.01, hi=3600.0, read_only=True, unit="s")
    log_sync_period: float = setting(
        0.05,
        "seconds between fsyncs of the transition log (records are written at once, so SIGKILL loses none; this bounds loss on power failure)",
        lo=0.0,
        hi=60.0,
        read_only=True,
        unit="s",
    )

    @property
    def observation_model(self) -> bool:
        """Poses are noisy observations of hidden cells (:mod:`irld_ros.core.observation`)."""
        return self.pose_noise_std > 0 or self.pose_with_covariance or self.estimate_pose_noise

    @property
    def noise_estimated(self) -> bool:
        """The observation model's noise is estimated from the poses (``estimate_pose_noise``
        with ``pose_noise_std`` 0)."""
        return self.estimate_pose_noise and self.pose_noise_std == 0

    def validate(self) -> NodeSettings:
        """Check every field; raise ParameterError naming the first bad one."""
        for f in fields(self):
            check_setting(f.name, getattr(self, f.name))
        return self

    def with_updates(self, **changes: Any) -> NodeSettings:
        """A validated copy with some fields changed."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ParameterError(f"unknown node settings {sorted(unknown)}")
        return replace(self, **changes).validate()


CONFIG_NAMES: tuple[str, ...] = tuple(f.name for f in fields(EstimatorConfig))
"""The node's estimator parameters (EstimatorConfig fields), in declaration order."""
SETTING_NAMES: tuple[str, ...] = tuple(f.name for f in fields(NodeSettings))
"""The node-only parameters (NodeSettings fields), in declaration order."""


AT_ONCE = "at once"
AT_NEXT_UPDATE = "at the next update"
AT_NEXT_MAP = "at the next map message"
AT_RESTART = "at restart"

APPLIES: dict[str, str] = {
    "forgetting_factor": AT_NEXT_UPDATE,  # a weight of the next fit's data
    "goal_reward": AT_NEXT_MAP,  # part of the map built from the 'map' (or a nav2 map_file) + 'goal' topics
}
"""When a change of a NodeSettings field takes effect, where it is not :data:`AT_ONCE`
(read-only fields: :data:`AT_RESTART`; EstimatorConfig fields: :data:`AT_NEXT_UPDATE`)."""


def parameter_info(name: str) -> dict[str, Any]:
    """Metadata (help, lo, hi, choices, read_only, unit, default, applies) of one node
    parameter, an EstimatorConfig or a NodeSettings field."""
    info = field_info(name) if name in CONFIG_NAMES else setting_info(name)
    return info | {"applies": applies(name, info)}


def applies(name: str, info: dict[str, Any] | None = None) -> str:
    """When a change of parameter ``name`` takes effect: at once, at the next update, at the
    next map message or at restart (read-only parameters)."""
    info = info if info is not None else (field_info(name) if name in CONFIG_NAMES else setting_info(name))
    if info.get("read_only"):
        return AT_RESTART
    if name in CONFIG_NAMES:
        return AT_NEXT_UPDATE  # the estimator settings of the next fit
    return APPLIES.get(name, AT_ONCE)


def setting_info(name: str) -> dict[str, Any]:
    """help / lo / hi / choices / read_only / unit / default of one NodeSettings field."""
    return settings_info(NodeSettings, name, "node setting")


def check_setting(name: str, value: Any) -> None:
    """Validate one NodeSettings value; raise ParameterError with the reason."""
    check_value(name, value, setting_info(name))
    if name in ("occupancy_tiles", "region_tiles"):
        parse_occupancy_tiles(value, what=name)


def parse_occupancy_tiles(text: str, *, what: str = "occupancy_tiles") -> dict[int, str]:
    """``"0:land,100:pit"`` -> ``{0: "land", 100: "pit"}`` (``occupancy_tiles``, ``region_tiles``);
    raise ParameterError naming ``what`` if malformed."""
    mapping: dict[int, str] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        value, sep, name = item.partition(":")
        try:
            v = int(value)
        except ValueError:
            v = None
        if not sep or v is None or not -1 <= v <= 100 or not name.strip():
            raise ParameterError(f"{what} entry {item!r} must be 'value:name' with an integer value in -1..100")
        if v in mapping:
            raise ParameterError(f"{what} maps value {v} twice")
        mapping[v] = name.strip()
    if not mapping:
        raise ParameterError(f"{what} must map at least one value to a tile type, got {text!r}")
    return mapping
