"""The values the node reads from a pose or action message, taken from its serialized (CDR) bytes.

The node subscribes to ``human/pose`` and ``human/action`` with ``raw=True``: rclpy then
hands over the message as it came off the wire, and building the nested Python message
objects (Header, Time, Pose, Point, Quaternion ...), most of the cost of taking a sample,
is skipped.  :func:`pose_values` and :func:`twist_values` read exactly the fields the node
uses from the bytes of ``geometry_msgs/PoseStamped`` and ``geometry_msgs/TwistStamped``
(and :func:`pose_covariance_values`, ``geometry_msgs/PoseWithCovarianceStamped``):

    header: int32 sec, uint32 nanosec, string frame_id (uint32 length incl. NUL, bytes)
    then 7 (pose: position x y z, orientation x y z w), 7 + 36 (the pose and its 6 x 6
    covariance) or 6 (twist: linear x y z, angular x y z) float64, aligned to 8 bytes
    (XCDR1) or 4 (XCDR2) from the payload start

after the 4-byte encapsulation header (representation id: 0/1 = CDR big/little endian,
6/7 = plain CDR2 big/little endian).  Bytes in any other representation, or too short,
are deserialized by rclpy (:func:`rclpy.serialization.deserialize_message`) instead, so
the values are the same either way.  Bytes that are no message of the type at all
(truncated, garbage, from a hostile publisher) give None: every function here is total.
"""

from __future__ import annotations

import struct
from typing import Any

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

_ALIGN = {0: 8, 1: 8, 6: 4, 7: 4}
"""Alignment of float64 per CDR representation id (XCDR1: 8, XCDR2: 4)."""

Values = tuple[str, int, tuple[float, ...]]
"""(header.frame_id, header stamp in ns, the float64 fields in order)."""


def decode_stamped(data: bytes, n_doubles: int) -> Values | None:
    """(frame_id, stamp_ns, doubles) of a serialized Header + ``n_doubles`` float64; None if not plain CDR."""
    if len(data) < 16:
        return None
    rep = (data[0] << 8) | data[1]
    align = _ALIGN.get(rep)
    if align is None:
        return None
    end = "<" if rep & 1 else ">"
    sec, nanosec, length = struct.unpack_from(end + "iII", data, 4)
    start = 16 + length  # offsets below count from the payload start (byte 4)
    offset = start - 4
    offset += -offset % align
    if length < 1 or 4 + offset + 8 * n_doubles > len(data):
        return None
    frame_id = data[16 : start - 1].decode("utf-8", errors="replace")
    return frame_id, sec * 1_000_000_000 + nanosec, struct.unpack_from(f"{end}{n_doubles}d", data, 4 + offset)


def pose_values(data: bytes) -> Values | None:
    """(frame_id, stamp_ns, (px, py, pz, qx, qy, qz, qw)) of a serialized PoseStamped; None if malformed."""
    values = decode_stamped(data, 7)
    if values is None:
        msg = _deserialized(data, PoseStamped)
        if msg is None:
            return None
        p, q = msg.pose.position, msg.pose.orientation
        values = msg.header.frame_id, _stamp_ns(msg), (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    return values


def pose_covariance_values(data: bytes) -> Values | None:
    """(frame_id, stamp_ns, (px, py, pz, qx, qy, qz, qw, c0, ..., c35)) of a serialized
    PoseWithCovarianceStamped: the pose, then its row-major 6 x 6 covariance (x, y, z, rot x,
    rot y, rot z), so the x and y variances are ``c0`` and ``c7``; None if malformed."""
    values = decode_stamped(data, 7 + 36)
    if values is None:
        msg = _deserialized(data, PoseWithCovarianceStamped)
        if msg is None:
            return None
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        values = msg.header.frame_id, _stamp_ns(msg), (p.x, p.y, p.z, q.x, q.y, q.z, q.w, *map(float, msg.pose.covariance))
    return values


def twist_values(data: bytes) -> Values | None:
    """(frame_id, stamp_ns, (lx, ly, lz, ax, ay, az)) of a serialized TwistStamped; None if malformed."""
    values = decode_stamped(data, 6)
    if values is None:
        msg = _deserialized(data, TwistStamped)
        if msg is None:
            return None
        v, w = msg.twist.linear, msg.twist.angular
        values = msg.header.frame_id, _stamp_ns(msg), (v.x, v.y, v.z, w.x, w.y, w.z)
    return values


def string_value(data: bytes) -> str | None:
    """The text of a serialized std_msgs/String; None if malformed."""
    msg = _deserialized(data, String)
    return None if msg is None else str(msg.data)


def _deserialized(data: bytes, msg_type: Any) -> Any:
    """rclpy's deserialization of ``data``, or None where the bytes are not a ``msg_type``."""
    try:
        return deserialize_message(data, msg_type)
    except Exception:  # noqa: BLE001 - rclpy raises RMWError / RuntimeError / ... on malformed CDR
        return None


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
