"""The estimator's ROS interface as plain facts: topics, QoS, services, rejection reasons,
occupancy codes.  No rclpy: the node, the bag reader / writer, replay, record, the demo
and the docs all read their names from here (``docs/interfaces.md`` describes them).

Topic names are relative (``human/pose``) so namespaces and remaps apply; the node's
outputs are private (``~/capability_map``).  A :class:`Qos` is the four policies that
matter for matching and playback, spelled as rosbag2 records them.
"""

from __future__ import annotations

from dataclasses import dataclass

from .core.gridworld import ACTIONS

# --------------------------------------------------------------------------- QoS

HISTORY = {"system_default": 0, "keep_last": 1, "keep_all": 2, "unknown": 3}
RELIABILITY = {"system_default": 0, "reliable": 1, "best_effort": 2, "unknown": 3, "best_available": 4}
DURABILITY = {"system_default": 0, "transient_local": 1, "volatile": 2, "unknown": 3, "best_available": 4}
INFINITE = (9223372036, 854775807)
"""RMW_DURATION_INFINITE as (sec, nsec), as Jazzy publishers offer it."""


@dataclass(frozen=True)
class Qos:
    """The QoS of a topic (the policies that decide matching and playback).

    Attributes:
        reliability: reliable | best_effort | system_default | ...
        durability: volatile | transient_local | system_default | ...
        history: keep_last | keep_all | system_default
        depth: queue depth of keep_last (0 = the implementation's default).
    """

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 10

    def to_yaml(self) -> str:
        """rosbag2's ``offered_qos_profiles`` text for one offer (enums as integers)."""
        inf = f"\n    sec: {INFINITE[0]}\n    nsec: {INFINITE[1]}"
        return (
            f"- history: {HISTORY[self.history]}\n  depth: {self.depth}\n  reliability: {RELIABILITY[self.reliability]}\n"
            f"  durability: {DURABILITY[self.durability]}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n"
            f"  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false"
        )


LATCHED = Qos(reliability="reliable", durability="transient_local", depth=1)
"""Results a late joiner must get (as nav2's map_server publishes maps): reliable, transient_local, depth 1."""
SAMPLE_WRITER = Qos(reliability="reliable", durability="volatile", depth=100)
"""What a publisher of poses and actions offers (the contract, and ``irld-ros simulate`` / the demo person)."""
SAMPLE_READER = Qos(reliability="best_effort", durability="volatile", depth=1000)
"""The node's reader of poses and actions: best effort, so it matches both reliable writers
(the contract, bags) and best-effort ones (trackers and sensor drivers publish with
SensorDataQoS; REP 2003 asks sensor-data readers for best effort for this reason); deeper
than the writers, so bursts are not lost.  Best effort means a sample lost on the wire is
not sent again; for a lossless link from a reliable writer set the node's standard
``qos_overrides./<ns>/human/pose.subscription.reliability:=reliable`` (and the same for
``human/action``): the node honours ``qos_overrides`` for reliability, history and depth
of its three input readers (:data:`READER_OVERRIDES`)."""
EPISODE_QOS = Qos(reliability="reliable", durability="volatile", depth=10)
"""Episode markers ("start" / "end"), as a publisher offers them: reliable (a lost marker
would merge or split episodes)."""
EPISODE_READER = Qos(reliability="reliable", durability="volatile", depth=1000)
"""The node's reader of episode markers: reliable, and as deep as the sample readers, so a
burst of markers (one-step episodes, a replay at full speed) waits in the reader instead
of replacing its oldest; a best-effort publisher needs
``qos_overrides./<ns>/human/episode.subscription.reliability:=best_effort``."""
READER_OVERRIDES = ("history", "depth", "reliability")
"""The QoS policies of the node's input readers (pose, action, episode) that the standard
``qos_overrides.<topic>.subscription.<policy>`` parameters may set at start-up."""
DIAGNOSTICS_QOS = Qos(reliability="reliable", durability="volatile", depth=10)

# ------------------------------------------------------------------------ topics


@dataclass(frozen=True)
class Topic:
    """One topic of the node: relative name, message type (``pkg/msg/Type``), QoS."""

    name: str
    type: str
    qos: Qos


POSE = Topic("human/pose", "geometry_msgs/msg/PoseStamped", SAMPLE_WRITER)
POSE_WITH_COVARIANCE_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"
"""The other type of ``human/pose`` (node parameter ``pose_with_covariance``; a bag may
record either): the pose with its covariance, which sets each pose's standard deviation."""
POSE_TYPES = (POSE.type, POSE_WITH_COVARIANCE_TYPE)
ACTION = Topic("human/action", "geometry_msgs/msg/TwistStamped", SAMPLE_WRITER)
EPISODE = Topic("human/episode", "std_msgs/msg/String", EPISODE_QOS)
MAP = Topic("map", "nav_msgs/msg/OccupancyGrid", LATCHED)
GOAL = Topic("goal", "geometry_msgs/msg/PoseStamped", LATCHED)
GOAL_CANDIDATES = Topic("goal_candidates", "geometry_msgs/msg/PoseArray", LATCHED)
"""Candidate goals (map frame): the goal of the episodes that begin after it is hidden among
them (marginalised, :mod:`irld_ros.node.tasks`) until a ``goal`` message names it; read
where ``goal`` is (the map topics, or a goal-less ``map_file``)."""
REGIONS = Topic("regions", "nav_msgs/msg/OccupancyGrid", LATCHED)
"""Tile types on the ``map`` topic's grid (values -> tile types by ``region_tiles``); once one
came, ``map`` is read as nav2 occupancy and the person grid is built as for a building map."""
INPUTS: tuple[Topic, ...] = (POSE, ACTION, EPISODE, MAP, GOAL, REGIONS, GOAL_CANDIDATES)
"""Every demonstration topic, as the node reads them and bags record them."""

PERSON_MODEL = Topic("~/person_model", "irld_msgs/msg/PersonModel", LATCHED)
"""The estimate after each fit, one consistent message: P(outcome | tile type, action) with its
std, the identifiable flags, beta, gamma, backup, the data used (``irld_msgs/msg/PersonModel.msg``;
fields from :func:`irld_ros.node.person_model.person_model_fields`)."""
CAPABILITY_MAP = Topic("~/capability_map", "nav_msgs/msg/OccupancyGrid", LATCHED)
CAPABILITY_STD = Topic("~/capability_std", "nav_msgs/msg/OccupancyGrid", LATCHED)
"""Laplace standard deviation of each cell's capability value, 0-100 like the value; -1 where the value is -1."""
CAPABILITY_MAP_FINE = Topic("~/capability_map_fine", "nav_msgs/msg/OccupancyGrid", LATCHED)
"""The capability map on a building map's nav2 grid and frame (only for a building map; docs/maps.md)."""
MARKERS = Topic("~/markers", "visualization_msgs/msg/MarkerArray", LATCHED)
GOAL_POSTERIOR = Topic("~/goal_posterior", "std_msgs/msg/Float64MultiArray", LATCHED)
"""While the goal is hidden among ``goal_candidates``: per buffered episode of that set, its
id and the posterior of each candidate (:func:`irld_ros.ros.convert.goal_posterior_msg`)."""
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTICS_QOS)
OUTPUTS: tuple[Topic, ...] = (
    PERSON_MODEL,
    CAPABILITY_MAP,
    CAPABILITY_STD,
    CAPABILITY_MAP_FINE,
    MARKERS,
    GOAL_POSTERIOR,
    DIAGNOSTICS,
)


def person_model_layout(tile_names: tuple[str, ...]) -> list[tuple[str, int, str]]:
    """(field, length, index) of the array fields of ``~/person_model`` for a map of ``tile_names``.

    Row-major over (tile type k, action a, outcome o): ``probs[(k * A + a) * O + o]`` =
    P(o | k, a), with A = O = 5 (:data:`~irld_ros.core.gridworld.ACTIONS`).
    """
    K, A = len(tile_names), len(ACTIONS)
    return [
        ("tile_types", K, "k"),
        ("actions", A, "a"),
        ("outcomes", A, "o"),
        ("probs", K * A * A, f"(k * {A} + a) * {A} + o"),
        ("prob_std", K * A * A, f"(k * {A} + a) * {A} + o"),
        ("action_identifiable", K * A, f"k * {A} + a"),
        ("identifiable", K, "k"),
    ]


SERVICE_RESET = "~/reset"
SERVICE_UPDATE_NOW = "~/update_now"
SERVICE_SAVE = "~/save"
SERVICES: tuple[str, ...] = (SERVICE_RESET, SERVICE_UPDATE_NOW, SERVICE_SAVE)
"""std_srvs/srv/Trigger services of the node."""
SERVICE_GET_CAPABILITY = ("~/get_capability", "irld_msgs/srv/GetCapability")
"""Points (map frame) or cells -> capability value, its std, tile type, known (:func:`irld_ros.node.queries.capability_at`)."""
SERVICE_EVALUATE_PATH = ("~/evaluate_path", "irld_msgs/srv/EvaluatePath")
"""A nav_msgs/Path -> per-step P(intended move), completion probability, expected steps (:func:`irld_ros.node.queries.evaluate_path`)."""
SERVICE_GET_CAPABILITY_MAP = ("~/get_capability_map", "nav_msgs/srv/GetMap")
"""The current ``~/capability_map``, as nav2's map_server answers ``map_server/map``."""
QUERY_SERVICES: tuple[tuple[str, str], ...] = (SERVICE_GET_CAPABILITY, SERVICE_EVALUATE_PATH, SERVICE_GET_CAPABILITY_MAP)
"""The services a planner calls: (name, type)."""
SERVICE_QOS = Qos(reliability="reliable", durability="volatile", depth=1000)
"""The node's services: deeper than rclpy's default of 10, so that many clients calling at
once each get an answer (a keep_last request reader drops what it has no room for)."""

# ------------------------------------------------------------- rejection reasons
# Counted in /diagnostics as "rejected.<reason>"; defined in core, whose pairing counts them.

from .core.rejections import *  # noqa: E402, F403  (POSE_OFF_MAP, ..., REJECTION_REASONS)

# -------------------------------------------------------------- occupancy codes

UNKNOWN = -1
"""OccupancyGrid value of a cell the estimate says nothing about (no estimate, not identifiable)."""
FREE = 0
"""Capability 0: every intended move happens."""
CANNOT_MOVE = 100
"""Capability 100: no intended move ever happens."""
