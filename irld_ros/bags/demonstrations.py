"""What ``irld_ros`` keeps in a bag: the demonstration topics and the ground-truth record.

Topics (docs/interfaces.md): ``human/pose`` (PoseStamped), ``human/action``
(TwistStamped), ``human/episode`` (String "start"/"end"), ``map`` (OccupancyGrid,
latched), ``goal`` (PoseStamped, latched).  :func:`read_demonstrations` turns them
into :class:`~irld_ros.core.demos.Transitions` with the shared pairing rule of
:mod:`irld_ros.core.pairing` and the grid geometry.

The MCAP metadata record ``irld_ros`` holds, as strings: ``map_yaml`` (the map in the
documented YAML format, incl. rewards, starts, wrap and true dynamics),
``true_probs_json`` (K x 5 x 5), ``settings_json`` (how the person was simulated) and
``geometry_json`` (GridGeometry fields).  The map YAML is authoritative for rewards: an
OccupancyGrid cannot carry a multi-goal reward map.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.demos import Transitions
from ..core.errors import BagError, IRLDError
from ..core.geometry import GridGeometry, action_of_velocity
from ..core.gridworld import TileMap, parse_map, successors
from ..core.pairing import PairingStats, make_pairer, to_transitions
from ..interfaces import INPUTS, Qos
from .reader import BagReader
from .schema import canonical_type

METADATA_NAME = "irld_ros"

TOPICS: dict[str, tuple[str, Qos]] = {t.name: (t.type, t.qos) for t in INPUTS}
"""Relative topic name -> (message type, QoS) of every demonstration topic."""

DEFAULT_STAY_SPEED = 0.1
"""m/s: intended speeds below this are "stay" when a bag does not say otherwise."""


@dataclass
class BagTruth:
    """The content of the ``irld_ros`` metadata record.

    Attributes:
        tile_map: the map (rewards, starts, wrap, true dynamics spec).
        true_probs: (K, 5, 5) true outcome probabilities, or None.
        settings: how the demonstrations were simulated (beta, gamma, backup, ...).
        geometry: where the grid lies in the map frame.
    """

    tile_map: TileMap
    true_probs: np.ndarray | None
    settings: dict[str, Any]
    geometry: GridGeometry

    def to_record(self) -> dict[str, str]:
        """The metadata record's string entries."""
        from ..core.gridworld import map_to_dict

        rec = {
            "map_yaml": yaml.safe_dump(map_to_dict(self.tile_map), sort_keys=False),
            "settings_json": json.dumps(self.settings, sort_keys=True),
            "geometry_json": json.dumps(asdict(self.geometry)),
        }
        if self.true_probs is not None:
            rec["true_probs_json"] = json.dumps(np.asarray(self.true_probs).tolist())
        rec["sha256"] = _digest(rec)
        return rec

    @staticmethod
    def from_record(record: dict[str, str], source: str) -> BagTruth:
        """Parse a metadata record; BagError naming the bad entry."""
        if "sha256" in record and record["sha256"] != _digest(record):
            raise BagError(f"{source}: the {METADATA_NAME!r} metadata record is corrupted (its sha256 does not match its entries)")
        if "map_yaml" not in record:
            raise BagError(f"{source}: the {METADATA_NAME!r} metadata record has no 'map_yaml' entry")
        try:
            tile_map = parse_map(yaml.safe_load(record["map_yaml"]), source=f"{source} map_yaml")
        except yaml.YAMLError as exc:
            raise BagError(f"{source}: map_yaml is not valid YAML: {str(exc).splitlines()[0]}") from None
        except IRLDError as exc:
            raise BagError(str(exc)) from None
        try:
            settings = json.loads(record.get("settings_json", "{}"))
            true_probs = np.array(json.loads(record["true_probs_json"]), dtype=np.float64) if "true_probs_json" in record else None
            geometry = GridGeometry(**json.loads(record["geometry_json"])) if "geometry_json" in record else GridGeometry(*tile_map.shape)
        except (ValueError, TypeError) as exc:
            raise BagError(f"{source}: the {METADATA_NAME!r} metadata record is malformed: {exc}") from None
        if true_probs is not None and true_probs.shape != (tile_map.n_tile_types, 5, 5):
            raise BagError(f"{source}: true_probs_json has shape {list(true_probs.shape)}, expected [{tile_map.n_tile_types}, 5, 5]")
        if (geometry.height, geometry.width) != tile_map.shape:
            raise BagError(
                f"{source}: geometry_json is {geometry.height} x {geometry.width} but the map is {tile_map.shape[0]} x {tile_map.shape[1]}"
            )
        return BagTruth(tile_map, true_probs, settings if isinstance(settings, dict) else {}, geometry)


def _digest(record: dict[str, str]) -> str:
    """sha256 of a record's entries (all but ``sha256``): MCAP metadata records carry no CRC."""
    body = json.dumps({k: v for k, v in record.items() if k != "sha256"}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def read_truth(bag: BagReader) -> BagTruth | None:
    """The bag's ``irld_ros`` record, or None if it has none."""
    record = bag.metadata.get(METADATA_NAME)
    return None if record is None else BagTruth.from_record(record, str(bag.path))


@dataclass
class BagDemonstrations:
    """Demonstrations read from a bag, ready for ``Estimator.fit``.

    Attributes:
        tile_map: the map; geometry: the map-frame geometry used to find cells.
        transitions: the paired (s, a, s') with episode ids.
        stats: what the pairing kept and dropped.
        truth: the ground-truth record if the bag carries one.
        topics: relative name -> recorded topic name actually used.
    """

    tile_map: TileMap
    geometry: GridGeometry
    transitions: Transitions
    stats: PairingStats
    truth: BagTruth | None
    topics: dict[str, str] = field(default_factory=dict)


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _check_type(bag: BagReader, name: str, recorded: str, want: str) -> None:
    try:
        ok = canonical_type(recorded) == want
    except BagError:
        ok = False
    if not ok:
        raise BagError(f"bag {str(bag.path)!r}: topic {name!r} has message type {recorded!r}; expected {want}")


def _geometry_of_grid(msg: Any, tile_map: TileMap) -> GridGeometry:
    info = msg.info
    H, W = tile_map.shape
    if (int(info.height), int(info.width)) != (H, W):
        raise BagError(f"the bag's OccupancyGrid is {info.height} x {info.width} cells but the map is {H} x {W}")
    return GridGeometry(
        H, W, float(info.resolution), float(info.origin.position.x), float(info.origin.position.y), str(msg.header.frame_id) or "map"
    )


def read_demonstrations(
    path: str | Path,
    *,
    tile_map: TileMap | None = None,
    stay_speed: float | None = None,
    max_gap_s: float | None = None,
    tolerance_s: float = 0.0,
    use_markers: bool | None = None,
) -> BagDemonstrations:
    """Transitions from a bag's ``human/pose``, ``human/action`` and ``human/episode``.

    Args:
        tile_map: the map; default the bag's ``irld_ros`` record (BagError if neither).
        stay_speed: m/s below which an action is "stay"; default the bag's settings, else 0.1.
        max_gap_s: split episodes where paired samples are further apart; default
            1.5 sample periods (the bag's sample rate, else the median stamp spacing).
        tolerance_s: largest stamp difference of a pose and its action.
        use_markers: delimit episodes by ``human/episode`` markers in log-time order
            (:class:`~irld_ros.core.pairing.MarkerPairer`) rather than by time gaps
            (:class:`~irld_ros.core.pairing.GapPairer`); default: markers only in bags
            ``irld-ros simulate`` wrote, whose log times are exact.

    Raises:
        BagError: unreadable bag, missing topic, wrong message type, or no usable
            transitions (with the pairing counts).
    """
    bag = BagReader(path)
    source = str(bag.path)
    truth = read_truth(bag)
    if tile_map is None:
        if truth is None:
            raise BagError(f"bag {source!r} has no {METADATA_NAME!r} metadata record with the map; give the map (--map)")
        tile_map = truth.tile_map
    settings = truth.settings if truth is not None else {}
    used: dict[str, str] = {}
    for name in ("human/pose", "human/action"):
        info = bag.find_topic(name)
        if info is None:
            raise BagError(f"bag {source!r} has no {name!r} topic; it has {sorted(bag.topics) or 'no topics'}")
        _check_type(bag, info.name, info.type, TOPICS[name][0])
        used[name] = info.name
    for name in ("human/episode", "map"):
        info = bag.find_topic(name)
        if info is not None:
            _check_type(bag, info.name, info.type, TOPICS[name][0])
            used[name] = info.name

    geometry = truth.geometry if truth is not None and truth.tile_map.shape == tile_map.shape else None
    if geometry is None and "map" in used:
        for m in bag.messages([used["map"]], decode=True):
            geometry = _geometry_of_grid(m.msg, tile_map)
            break
    if geometry is None:
        geometry = GridGeometry(*tile_map.shape)
    stay = float(stay_speed if stay_speed is not None else settings.get("stay_speed", DEFAULT_STAY_SPEED))

    events: list[tuple[str, int, Any]] = []
    for m in bag.messages(list(used.values()), decode=True):
        if m.topic == used["human/pose"]:
            p = m.msg.pose.position
            events.append(("pose", m.log_time_ns, (_stamp_ns(m.msg), geometry.cell_of(float(p.x), float(p.y)))))
        elif m.topic == used["human/action"]:
            v = m.msg.twist.linear
            events.append(("action", m.log_time_ns, (_stamp_ns(m.msg), action_of_velocity(float(v.x), float(v.y), stay_speed=stay))))
        elif m.topic == used.get("human/episode"):
            events.append(("marker", m.log_time_ns, str(m.msg.data)))
    events.sort(key=lambda e: e[1])  # stable: files and topics interleaved by log time

    if max_gap_s is None:
        rate = settings.get("sample_rate")
        if isinstance(rate, (int, float)) and rate > 0:
            max_gap_s = 1.5 / float(rate)
        else:
            stamps = np.unique([e[2][0] for e in events if e[0] == "pose"])
            steps = np.diff(stamps)
            max_gap_s = 1.5 * float(np.median(steps)) / 1e9 if steps.size else None
    if use_markers is None:  # trust the markers' log times only in bags irld-ros simulate wrote
        use_markers = truth is not None and "sample_rate" in settings and "human/episode" in used
    pairer = make_pairer(
        max_gap_ns=None if max_gap_s is None else int(round(max_gap_s * 1e9)),
        tolerance_ns=int(round(tolerance_s * 1e9)),
        use_markers=use_markers,
    )
    episodes = []
    for kind, _, value in events:
        if kind == "pose":
            episodes.extend(pairer.add_pose(*value))
        elif kind == "action":
            episodes.extend(pairer.add_action(*value))
        else:
            episodes.extend(pairer.marker(value))
    episodes.extend(pairer.flush())
    stats = pairer.stats
    transitions = to_transitions(episodes, width=tile_map.shape[1], succ=successors(tile_map), stats=stats)
    if len(transitions) == 0:
        raise BagError(f"bag {source!r} yields no usable transitions: {stats.summary()}")
    return BagDemonstrations(tile_map, geometry, transitions, stats, truth, used)
