"""Hand-built bags for tests: demonstration messages written in log-time order (log time = position).

The designed map's geometry (7 x 7, 1 m cells): cell (r, c) has its centre at
x = c + 0.5, y = 6.5 - r.  Used by the bag reader's tests and by the offline-equals-online
test over DDS.
"""

from __future__ import annotations

from pathlib import Path

from irld_ros.bags import BagWriter, Qos
from irld_ros.bags.demonstrations import TOPICS

MS = 1_000_000
S = 1000 * MS
VELOCITY = {0: (0.0, 1.0), 1: (1.0, 0.0), 2: (0.0, -1.0), 3: (-1.0, 0.0), 4: (0.0, 0.0)}


class HandBag:
    """Messages of a hand-built bag, written in log-time order (log time = position)."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, dict]] = []

    def pose(self, t: int, cell: tuple[float, float], frame: str = "map", z: float = 0.0) -> HandBag:
        r, c = cell
        position = {"x": c + 0.5, "y": 6.5 - r, "z": z}
        self.messages.append(("/human/pose", {"header": header(t, frame), "pose": {"position": position, "orientation": {"w": 1.0}}}))
        return self

    def action(self, t: int, a: int, frame: str = "map", speed: float = 1.0, z: float = 0.0, angular: float = 0.0) -> HandBag:
        vx, vy = VELOCITY[a]
        linear = {"x": vx * speed, "y": vy * speed, "z": z}
        self.messages.append(("/human/action", {"header": header(t, frame), "twist": {"linear": linear, "angular": {"z": angular}}}))
        return self

    def sample(self, t: int, cell: tuple[float, float], a: int) -> HandBag:
        return self.pose(t, cell).action(t, a)

    def command(self, text: str) -> HandBag:
        self.messages.append(("/human/episode", {"data": text}))
        return self

    def write(
        self, path: Path, *, truth=None, topics: tuple[str, ...] = ("human/pose", "human/action", "human/episode"), period_ns: int = 1
    ) -> Path:
        """The bag at ``path`` with ``topics``, message i logged at ``(i + 1) period_ns`` (and the
        ``irld_ros`` record of ``truth``, a BagTruth, if given)."""
        with BagWriter(path) as bag:
            for name in topics:
                bag.add_topic("/" + name, TOPICS[name][0], Qos())
            for i, (topic, msg) in enumerate(self.messages):
                bag.write(topic, msg, log_time_ns=(i + 1) * period_ns)
            if truth is not None:
                bag.add_metadata("irld_ros", truth.to_record())
        return path


def header(t: int, frame: str) -> dict:
    return {"stamp": {"sec": t // S, "nanosec": t % S}, "frame_id": frame}
