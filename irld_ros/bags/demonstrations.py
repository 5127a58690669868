"""What ``irld_ros`` keeps in a bag: the demonstration topics and the ground-truth record.

Topics (docs/interfaces.md): ``human/pose`` (PoseStamped, or PoseWithCovarianceStamped,
whose covariance sets each pose's standard deviation), ``human/action``
(TwistStamped; optional: a bag without it is a pose-only track, read with
``pose_only``), ``human/episode`` (String "start"/"end"), ``map`` (OccupancyGrid,
latched), ``goal`` (PoseStamped, latched; a bag whose episodes have their own goals has
one before each episode: an episode's task is the goal in effect when it began, rule 5 of
:mod:`irld_ros.core.pairing`, and the fit pools the tasks), ``goal_candidates`` (PoseArray:
the goal of the episodes after it hidden among them).  Tasks are kept as the node keeps them
(:class:`~irld_ros.node.tasks.TaskTable`): before any goal message an episode is for the
map's goal, or, on a map of candidate goals or one that lists several goals, for one of them
unknown (:func:`~irld_ros.node.tasks.map_task`, said in :attr:`BagDemonstrations.notes`),
never for all of them at once; the fit takes the tasks the episodes use.
:func:`read_demonstrations` turns them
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
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.bounds import load_yaml, shorten
from ..core.demos import Transitions
from ..core.errors import BagError, IRLDError, ParameterError
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap, successors
from ..core.maps.grid_yaml import parse_map
from ..core.observation import NoisyEpisode, episodes_of_transitions
from ..core.pairing import PairingSettings, PairingStats, Transition, to_transitions
from ..core.tasks import GOAL_REWARD, goal_task_rewards, several_goals_note
from ..interfaces import (
    IMPOSSIBLE_MOVE,
    INPUTS,
    POSE_TYPES,
    POSE_WITH_COVARIANCE_TYPE,
    Qos,
)
from ..node.stream import SampleStream
from ..node.tasks import TaskTable, map_task
from .reader import BagReader
from .schema import canonical_type

METADATA_NAME = "irld_ros"

TOPICS: dict[str, tuple[str, Qos]] = {t.name: (t.type, t.qos) for t in INPUTS}
"""Relative topic name -> (message type, QoS) of every demonstration topic."""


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
        from ..core.maps.grid_yaml import map_to_dict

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
            tile_map = parse_map(load_yaml(record["map_yaml"], f"{source}: map_yaml", BagError), source=f"{source} map_yaml")
        except IRLDError as exc:
            raise BagError(str(exc)) from None
        try:
            settings = json.loads(record.get("settings_json", "{}"))
            true_probs = np.array(json.loads(record["true_probs_json"]), dtype=np.float64) if "true_probs_json" in record else None
            geometry = GridGeometry(**json.loads(record["geometry_json"])) if "geometry_json" in record else GridGeometry(*tile_map.shape)
        except (ValueError, TypeError, RecursionError) as exc:
            raise BagError(f"{source}: the {METADATA_NAME!r} metadata record is malformed: {shorten(str(exc))}") from None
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
        pairing: the pairing settings used.
        episodes: with an observation model (``pose_noise_std`` > 0, or poses with covariances), the poses of each
            run of consecutive steps and their actions, for
            :func:`~irld_ros.core.observation.fit_with_pose_noise`; else empty.
        pose_noise_std: the observation model's pose noise (m); 0 = exact poses, or estimated.
        estimate_pose_noise: the noise is estimated from the poses (``pose_noise_std`` 0).
        notes: warnings on how the bag was read, one line each (a map listing several goals
            read as candidates, :func:`~irld_ros.core.tasks.several_goals_note`).
    """

    tile_map: TileMap
    geometry: GridGeometry
    transitions: Transitions
    stats: PairingStats
    truth: BagTruth | None
    topics: dict[str, str] = field(default_factory=dict)
    pairing: PairingSettings = field(default_factory=PairingSettings)
    episodes: list[NoisyEpisode] = field(default_factory=list)
    pose_noise_std: float = 0.0
    notes: list[str] = field(default_factory=list)
    estimate_pose_noise: bool = False


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _check_type(bag: BagReader, name: str, recorded: str, *want: str) -> None:
    try:
        ok = canonical_type(recorded) in want
    except BagError:
        ok = False
    if not ok:
        raise BagError(f"bag {str(bag.path)!r}: topic {name!r} has message type {recorded!r}; expected {' or '.join(want)}")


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
    pairing: PairingSettings | None = None,
    pose_noise_std: float = 0.0,
    estimate_pose_noise: bool = True,
) -> BagDemonstrations:
    """Transitions from a bag's ``human/pose``, ``human/action`` and ``human/episode``.

    The messages are taken in log-time order, the order in which ``irld-ros replay``
    publishes them, and go through the node's admission of a sample (frame, finite, on
    the grid) and the one pairing rule of :mod:`irld_ros.core.pairing`; a message's
    position in that order plays the role of its DDS source timestamp.  So the
    transitions are those the node accepts from a replay of the bag.

    Args:
        tile_map: the map; default the bag's ``irld_ros`` record (BagError if neither).
        pairing: stay speed, pairing tolerance, episode gap, step period, pose_only, queue
            bound; default :class:`~irld_ros.core.pairing.PairingSettings` (the node's
            defaults); ``pose_only`` is set for a bag without ``human/action``.
        pose_noise_std: > 0: the poses are noisy with this standard deviation (m); the
            steps are kept whatever their nearest cells (no impossible-move splits) and
            their poses returned as ``episodes``, while ``transitions`` keeps the steps
            whose nearest cells one move joins (counted as impossible moves otherwise); on
            a wrapping map a pose just off the grid is taken into it.  A
            PoseWithCovarianceStamped ``human/pose`` turns the observation model on too,
            each pose with the standard deviation of its covariance
            (:func:`~irld_ros.core.observation.pose_std_of_covariance`; ``pose_noise_std``
            where that is zero), as the node does (``pose_with_covariance``).
        estimate_pose_noise: with ``pose_noise_std`` 0, the observation model is on too and
            its noise estimated where the poses show it (the node's default
            ``estimate_pose_noise``, :func:`~irld_ros.core.fit.fit_dynamics`).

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
    pairing = pairing if pairing is not None else PairingSettings()
    used: dict[str, str] = {}
    for name in ("human/pose", "human/action", "human/episode", "map", "goal", "goal_candidates"):
        info = bag.find_topic(name)
        if info is not None:
            _check_type(bag, info.name, info.type, *(POSE_TYPES if name == "human/pose" else (TOPICS[name][0],)))
            used[name] = info.name
        elif name == "human/pose":
            raise BagError(f"bag {source!r} has no {name!r} topic; it has {sorted(bag.topics) or 'no topics'}")
    if "human/action" not in used and not pairing.pose_only:
        pairing = replace(pairing, pose_only=True)  # a pose-only track: the actions are unobserved

    geometry = truth.geometry if truth is not None and truth.tile_map.shape == tile_map.shape else None
    if geometry is None and "map" in used:
        for m in bag.messages([used["map"]], decode=True):
            geometry = _geometry_of_grid(m.msg, tile_map)
            break
    if geometry is None:
        geometry = GridGeometry(*tile_map.shape)

    events: list[tuple[int, str, Any]] = []
    kinds = {
        used[n]: n.removeprefix("human/") for n in ("human/pose", "human/action", "human/episode", "goal", "goal_candidates") if n in used
    }
    for m in bag.messages(list(kinds), decode=True):
        events.append((m.log_time_ns, kinds[m.topic], m.msg))
    events.sort(key=lambda e: e[0])  # stable: files and topics interleaved by log time

    if isinstance(pose_noise_std, bool) or not isinstance(pose_noise_std, (int, float)) or not pose_noise_std >= 0:
        raise ParameterError(f"pose_noise_std must be a finite number >= 0 (m), got {pose_noise_std!r}")
    covariance = "human/pose" in used and canonical_type(bag.topics[used["human/pose"]].type) == POSE_WITH_COVARIANCE_TYPE
    estimated = bool(estimate_pose_noise) and pose_noise_std == 0  # the node's rule (NodeSettings.noise_estimated)
    noisy = pose_noise_std > 0 or covariance or estimated  # the node's rule (NodeSettings.observation_model)
    rejected: Counter[str] = Counter()
    stream = SampleStream(tile_map, geometry, pairing, rejected=rejected, observation_model=noisy)
    stats = PairingStats()
    formed: list[Transition] = []
    tasks = TaskTable()  # the node's table: the map's task first, then each goal and candidate set as it comes
    stream.task = map_task(tasks, tile_map)
    on_map_task = -1  # the episodes opened before the first goal message, which take the map's task (-1: all)
    for published, (_, kind, msg) in enumerate(events):
        if kind in ("goal", "goal_candidates"):  # the task of the episodes that begin from now on (rule 5 of core.pairing)
            code = _goal_code(tasks, tile_map, geometry, msg, truth)
            if code is not None:
                stream.task, on_map_task = code, stream.episodes_seen if on_map_task < 0 else on_map_task
        elif kind == "episode":
            if stream.hold_command(str(msg.data), published):
                formed += stream.release()  # read in log-time order: applied at once (no reorder window)
        elif kind == "pose":
            stats.poses += 1
            formed += stream.pose(msg.header.frame_id, _stamp_ns(msg), pose_values(msg), published)
        else:
            stats.actions += 1
            formed += stream.action(msg.header.frame_id, _stamp_ns(msg), twist_values(msg), published)
    formed += stream.flush()
    succ = successors(tile_map)
    episodes: list[NoisyEpisode] = []
    if noisy:
        episodes = episodes_of_transitions(formed, geometry=geometry)
        possible = [t for t in formed if t.s_next in succ[t.s]]
        rejected[IMPOSSIBLE_MOVE] += len(formed) - len(possible)
        formed = possible
    transitions = to_transitions(formed)
    note = several_goals_note(tile_map)
    notes = [note] if note and (on_map_task < 0 or np.any(transitions.episode < on_map_task)) else []
    tile_map, codes = tasks.fit_map(tile_map, transitions.task)  # the tasks the episodes use, as a node update fits them
    recode = np.vectorize(codes.__getitem__, otypes=[np.int64])
    transitions = replace(transitions, task=recode(transitions.task) if len(transitions) else transitions.task)
    episodes = [replace(ep, task=codes[ep.task]) for ep in episodes]
    stats.paired, stats.transitions, stats.gap_splits = stream.paired, len(transitions), stream.gap_splits
    stats.episodes = transitions.n_episodes
    stats.rejected = {reason: n for reason, n in sorted(rejected.items()) if n}
    if len(transitions) == 0:
        raise BagError(
            f"bag {source!r} yields no usable transitions: {stats.summary()} "
            f"(pairing_tolerance {pairing.pairing_tolerance:g} s, episode_gap {pairing.episode_gap:g} s)"
        )
    return BagDemonstrations(
        tile_map, geometry, transitions, stats, truth, used, pairing, episodes, float(pose_noise_std), notes, estimated
    )


def _goal_code(tasks: TaskTable, tile_map: TileMap, geometry: GridGeometry, msg: Any, truth: BagTruth | None) -> int | None:
    """The task code of the episodes after a ``goal`` message (PoseStamped) or a ``goal_candidates``
    message (PoseArray: their candidate set), added to ``tasks`` if new, as the node takes them;
    None for a message with no pose or one off the grid, which changes nothing."""
    candidates = hasattr(msg, "poses")
    poses = list(msg.poses) if candidates else [msg.pose]
    cells = [geometry.cell_of(float(p.position.x), float(p.position.y)) for p in poses]
    if not cells or None in cells:
        return None
    rewards = [_goal_task(tile_map, cell, truth) for cell in cells if cell is not None]
    return tasks.add_candidates(rewards) if candidates else tasks.add(rewards[0])


def _goal_task(tile_map: TileMap, cell: tuple[int, int], truth: BagTruth | None) -> np.ndarray:
    """The reward map (S,) of an episode whose goal is ``cell``: the map's own rewards where the
    cell is the best of a map that lists no goals (its goal, as ``irld-ros simulate`` writes it);
    else the map's rewards, its listed goals replaced by this one
    (:func:`~irld_ros.core.tasks.goal_task_rewards`), rewarded as the simulation recorded it
    (``goals_per_episode``), else as the map lists it (a goal or candidate), else
    :data:`~irld_ros.core.tasks.GOAL_REWARD`."""
    recorded = {(int(r), int(c)): float(w) for r, c, w in (truth.settings.get("goals_per_episode") or [] if truth is not None else [])}
    listed = {(int(r), int(c)): float(w) for r, c, w in tile_map.candidates + tile_map.goals}
    own = tile_map.rewards[cell]
    if cell not in recorded and not tile_map.goals and own > 0 and own == tile_map.rewards.max():
        return tile_map.reward_of_state
    reward = recorded.get(cell, listed.get(cell, GOAL_REWARD))
    return goal_task_rewards(tile_map, [(*cell, reward)])[0]


def pose_values(msg: Any) -> tuple[float, ...]:
    """The float64 of a PoseStamped (position, orientation) or a PoseWithCovarianceStamped (and its
    covariance), in :meth:`~irld_ros.node.stream.SampleStream.pose`'s order."""
    inner = msg.pose.pose if hasattr(msg.pose, "covariance") else msg.pose
    p, q = inner.position, inner.orientation
    values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    covariance = tuple(msg.pose.covariance) if inner is not msg.pose else ()
    return tuple(float(v) for v in values + covariance)


def twist_values(msg: Any) -> tuple[float, ...]:
    """The float64 of a TwistStamped (linear, angular), in :meth:`~irld_ros.node.stream.SampleStream.action`'s order."""
    v, w = msg.twist.linear, msg.twist.angular
    return tuple(float(x) for x in (v.x, v.y, v.z, w.x, w.y, w.z))
