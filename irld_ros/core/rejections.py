"""Why the estimator refuses an input: the rejection reasons, counted in /diagnostics as
``rejected.<reason>`` and in a bag's pairing counts.

Defined here, in core, because the pairing of :mod:`irld_ros.core.pairing` counts them;
:mod:`irld_ros.interfaces` re-exports them with the rest of the ROS interface.
"""

from __future__ import annotations

__all__ = [
    "POSE_NOT_FINITE",
    "POSE_OFF_MAP",
    "WRONG_FRAME",
    "ACTION_NOT_FINITE",
    "OUT_OF_ORDER",
    "IN_FUTURE",
    "DUPLICATE",
    "POSE_WITHOUT_ACTION",
    "ACTION_WITHOUT_POSE",
    "PENDING_OVERFLOW",
    "IMPOSSIBLE_MOVE",
    "BUFFER_OVERFLOW",
    "NO_MAP",
    "INACTIVE",
    "INVALID_MAP",
    "INVALID_MAP_FILE",
    "INVALID_GOAL",
    "BAD_EPISODE_COMMAND",
    "MALFORMED",
    "REJECTION_REASONS",
]

POSE_NOT_FINITE = "pose_not_finite"
POSE_OFF_MAP = "pose_off_map"
WRONG_FRAME = "wrong_frame_id"
ACTION_NOT_FINITE = "action_not_finite"
OUT_OF_ORDER = "stamp_out_of_order"
IN_FUTURE = "stamp_in_future"
DUPLICATE = "duplicate"
POSE_WITHOUT_ACTION = "pose_without_action"
ACTION_WITHOUT_POSE = "action_without_pose"
PENDING_OVERFLOW = "pairing_queue_overflow"
IMPOSSIBLE_MOVE = "impossible_move"
BUFFER_OVERFLOW = "buffer_overflow_dropped_oldest"
NO_MAP = "no_map_yet"
INACTIVE = "node_inactive"
INVALID_MAP = "invalid_map"
INVALID_MAP_FILE = "invalid_map_file"
INVALID_GOAL = "invalid_goal"
BAD_EPISODE_COMMAND = "bad_episode_command"
MALFORMED = "malformed"

REJECTION_REASONS: dict[str, str] = {
    POSE_NOT_FINITE: "a pose with a NaN or infinite coordinate or orientation",
    POSE_OFF_MAP: "a pose outside the grid",
    WRONG_FRAME: "a pose or action whose header.frame_id is not the map's frame",
    ACTION_NOT_FINITE: "an action whose velocity is not finite or faster than core.bounds.MAX_SPEED (1000 m/s)",
    OUT_OF_ORDER: "a message stamped earlier than the previous one on its topic",
    IN_FUTURE: "a message stamped more than max_future ahead of the node's clock",
    DUPLICATE: "a message with the same stamp as the previous one on its topic",
    POSE_WITHOUT_ACTION: "a pose whose action never came within pairing_tolerance, followed by another step of its episode (that transition is lost)",
    ACTION_WITHOUT_POSE: "an action whose pose never came within pairing_tolerance",
    PENDING_OVERFLOW: "a sample dropped because max_pending samples already waited for a partner",
    IMPOSSIBLE_MOVE: "two consecutive cells that no single move joins (the episode is split there)",
    BUFFER_OVERFLOW: "the oldest transition dropped because max_transitions were buffered",
    NO_MAP: "input before any map was known",
    INACTIVE: "input while the lifecycle node is not active",
    INVALID_MAP: "a map or goal message that does not make a valid map",
    INVALID_MAP_FILE: "a map_file that does not load",
    INVALID_GOAL: "a goal message that is not a finite point on the map",
    BAD_EPISODE_COMMAND: "an episode marker that is neither 'start' nor 'end'",
    MALFORMED: "a pose, action or episode message whose bytes are not a message of its type (truncated or garbage)",
}
"""Every rejection reason and what it means (docs and log lines)."""
