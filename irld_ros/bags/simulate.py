"""A simulated person written to a bag: ``irld-ros simulate``.

The person is the Boltzmann-rational agent of :func:`irld_ros.core.demos.simulate_demos`
(the same draws as ``irld-ros experiment`` for the same seed: the map from ``seed``,
the demonstrations from ``default_rng(10_000 + seed)``).  Each episode of ``length``
steps becomes ``length + 1`` samples at ``sample_rate`` Hz: at step t the person is
seen at cell s_t (``human/pose``, the cell centre plus Gaussian noise) and shows the
intended action a_t (``human/action``, one cell per sample period in the action's
direction, zero for stay), both with the same header stamp.  The last action is the
person's next intended action, drawn from the policy and never executed
(docs/interfaces.md), or, without ``final_action``, not sent.  A tracker faster than
the steps (``pose_rate``, a multiple of ``sample_rate``) sends ``pose_rate /
sample_rate`` poses (each with the step's action) per step: between the steps at s_t and
s_{t+1} the person walks in a straight line from one cell centre to the next (a move
across a wrapping edge jumps halfway), so the pose at each step time is the step's cell;
with ``period_jitter`` too the person's steps are irregular while the tracker keeps its own
clock (:func:`tracker_schedule`), so a pose near a step time may be part-way along a move.  Episodes are bracketed by ``human/episode`` "start"/"end" and
separated by ``episode_gap_s`` of silence.  Before them the bag has the ``map`` and the
map's ``goal``; with goals per episode, each episode's ``goal`` just before its start
marker instead; on a map of candidate goals, a ``goal_candidates`` PoseArray of them, each
episode's goal hidden among them.  Each pose or action message is dropped
independently with probability ``drop_rate``.  Timing may be irregular: each sample
period drawn from ``(1 +- period_jitter) / sample_rate``, each action stamped up to
``action_jitter_s`` before or after its pose.  Noise, drops and jitter use their own
random stream, so the demonstrations do not depend on them.

Times start at :data:`T0_NS` (not the wall clock), so the same command writes the same
bag.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..core.demos import Simulation
from ..core.dynamics import table_from_spec
from ..core.errors import MapError, ParameterError
from ..core.geometry import GridGeometry, map_geometry, velocity_of_action
from ..core.gridworld import N_ACTIONS, TileMap
from ..core.scenarios import PersonModel
from ..core.tasks import TaskUnionMap
from ..interfaces import GOAL, GOAL_CANDIDATES, REGIONS
from .demonstrations import METADATA_NAME, TOPICS, BagTruth
from .writer import BagWriter

T0_NS = 1_700_000_000 * 1_000_000_000
"""Bag time of the first message (ns since the epoch; 2023-11-14)."""
DEFAULT_RESOLUTION = 1.0
"""Cell edge (m) of a map that does not give its own (every map but a building map)."""


@dataclass
class SimulationSettings(PersonModel):
    """How the simulated person and the observation are made (all recorded in the bag)."""

    seed: int = 0
    """seed of the map (random) and the demonstrations, as in ``irld-ros experiment``"""
    sample_rate: float = 2.0
    """the person's steps per second, each seen as one pose (and action) (Hz)"""
    pose_rate: float = 0.0
    """poses (and actions) per second of a tracker faster than the steps, a multiple of
    sample_rate (Hz); 0 = sample_rate, one pose per step"""
    final_action: bool = True
    """after an episode's last pose its next intended action is sent too; False: the last
    pose has none"""
    pose_noise: float = 0.0
    """standard deviation of Gaussian noise on each pose coordinate (m)"""
    drop_rate: float = 0.0
    """probability that any one pose or action message is lost"""
    episode_gap_s: float = 2.0
    """silence between episodes (s)"""
    period_jitter: float = 0.0
    """irregular steps: each step's period is drawn uniformly from [1 - j, 1 + j] / sample_rate
    (with a pose rate, the tracker's own clock stays regular)"""
    action_jitter_s: float = 0.0
    """each action is stamped (and logged) a uniform draw in [-j, j] s from its pose"""
    resolution: float | None = None
    """cell edge length (m); None = the map's own: a building map lies where its nav2 map
    does (its ``cell_size``, its origin; :func:`~irld_ros.core.geometry.map_geometry`), any
    other map has 1 m cells with the grid's bottom-left corner at the map-frame origin"""
    frame_id: str = "map"
    goals_per_episode: tuple[tuple[int, int, float], ...] = ()
    """goals (row, col, reward): each episode draws one (:meth:`PersonModel.scenario`), and
    a ``goal`` message before the episode says which; () = the map's reward, one ``goal``"""

    def validate(self) -> SimulationSettings:
        """One ParameterError naming the first bad setting."""

        def positive(name: str, value: Any) -> None:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")

        positive("sample rate", self.sample_rate)
        if self.resolution is not None:
            positive("resolution", self.resolution)
        positive("episode gap", self.episode_gap_s)
        if isinstance(self.pose_noise, bool) or not math.isfinite(self.pose_noise) or self.pose_noise < 0:
            raise ParameterError(f"pose noise must be a finite standard deviation >= 0 (m), got {self.pose_noise!r}")
        if not 0.0 <= self.drop_rate < 1.0:
            raise ParameterError(f"drop rate must be a probability in [0, 1), got {self.drop_rate!r}")
        if isinstance(self.period_jitter, bool) or not 0.0 <= self.period_jitter <= 0.5:
            raise ParameterError(f"period jitter must be a fraction of the sample period in [0, 0.5], got {self.period_jitter!r}")
        longest = 1.5 * (1.0 + self.period_jitter) / self.sample_rate
        if self.episode_gap_s <= longest:
            raise ParameterError(f"episode gap {self.episode_gap_s!r} s must exceed 1.5 longest sample periods ({longest:g} s)")
        shortest = (1.0 - self.period_jitter) / self.sample_rate
        if isinstance(self.action_jitter_s, bool) or not 0.0 <= self.action_jitter_s < shortest / 4:
            raise ParameterError(
                f"action jitter must be >= 0 s and below a quarter of the shortest sample period ({shortest / 4:g} s), got {self.action_jitter_s!r}"
            )
        if self.pose_rate != 0:
            positive("pose rate", self.pose_rate)
            ratio = self.pose_rate / self.sample_rate
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ParameterError(
                    f"pose rate {self.pose_rate!r} Hz must be 0 or a multiple of the sample rate ({self.sample_rate!r} Hz)"
                )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ParameterError(f"seed must be an integer >= 0, got {self.seed!r}")
        return self

    @property
    def poses_per_step(self) -> int:
        """Poses sent per step (``pose_rate / sample_rate``, 1 without a pose rate)."""
        return 1 if self.pose_rate == 0 else int(round(self.pose_rate / self.sample_rate))

    @property
    def speed(self) -> float:
        """Intended speed of a move (m/s): one cell per sample period (1 m cells while ``resolution`` is None)."""
        return (DEFAULT_RESOLUTION if self.resolution is None else self.resolution) * self.sample_rate

    def geometry(self, tile_map: TileMap) -> GridGeometry:
        """Where ``tile_map`` lies in the map frame (:func:`~irld_ros.core.geometry.map_geometry`).

        Raises:
            ParameterError: ``resolution`` is given and differs from a building map's ``cell_size``.
        """
        placement = tile_map.placement
        if self.resolution is not None and placement is not None and not math.isclose(self.resolution, placement.cell_size):
            raise ParameterError(
                f"resolution {self.resolution:g} m contradicts the building map's cell_size {placement.cell_size:g} m;"
                " leave the resolution out to use the map's own"
            )
        return map_geometry(tile_map, resolution=DEFAULT_RESOLUTION if self.resolution is None else self.resolution, frame_id=self.frame_id)


@dataclass
class SimulationReport:
    """What :func:`simulate_to_bag` wrote."""

    path: Path
    tile_map: TileMap
    true_probs: np.ndarray
    simulation: Simulation
    messages: int
    dropped: int
    duration_s: float
    """bag time from the first to the last message (s)"""


def _true_spec(tile_map: TileMap, probs: np.ndarray) -> dict[str, Any]:
    """The map's dynamics section, with a table wherever the spec does not give ``probs``."""
    spec = dict(tile_map.dynamics_spec or {})
    out: dict[str, Any] = {}
    for k, name in enumerate(tile_map.tile_names):
        entry = spec.get(name)
        try:
            same = entry is not None and np.allclose(table_from_spec(entry, name), probs[k])
        except MapError:
            same = False
        out[name] = entry if same else {"table": probs[k].tolist()}
    return out


def occupancy_values(tile_map: TileMap) -> list[int]:
    """Occupancy value of each tile type: land 0, pit 100, any other type 1 + its index."""
    return [0 if n == "land" else 100 if n == "pit" else 1 + k for k, n in enumerate(tile_map.tile_names)]


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000}, "frame_id": frame_id}


def _pose(stamp_ns: int, frame_id: str, x: float, y: float) -> dict[str, Any]:
    return {
        "header": _header(stamp_ns, frame_id),
        "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
    }


def _grid(tile_map: TileMap, geometry: GridGeometry, stamp_ns: int) -> dict[str, Any]:
    values = np.array(occupancy_values(tile_map), dtype=np.int64)
    data = values[tile_map.tiles[::-1]].reshape(-1)  # OccupancyGrid rows bottom first
    return {
        "header": _header(stamp_ns, geometry.frame_id),
        "info": {
            "map_load_time": _header(stamp_ns, "")["stamp"],
            "resolution": float(geometry.resolution),
            "width": geometry.width,
            "height": geometry.height,
            "origin": {
                "position": {"x": geometry.origin_x, "y": geometry.origin_y, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
        },
        "data": [int(v) for v in data],
    }


def simulate_to_bag(settings: SimulationSettings, out: str | Path, *, compression: str = "zstd") -> SimulationReport:
    """Simulate the person and write the bag (atomically: no file is left on failure)."""
    s = settings.validate()
    scenario = s.scenario(s.seed, s.goals_per_episode)
    return write_simulation(s, scenario.tile_map, scenario.true_probs, scenario.simulation, out, compression=compression)


def write_simulation(
    settings: SimulationSettings, tile_map: TileMap, probs: np.ndarray, sim: Simulation, out: str | Path, *, compression: str = "zstd"
) -> SimulationReport:
    """Write the episodes of ``sim`` (a person with true dynamics ``probs`` on ``tile_map``)
    as ``settings`` observe them (the module docstring; ``settings``' person model and seed
    are recorded, the noise and drops drawn from ``default_rng([seed, 1])``)."""
    s = settings.validate()
    if isinstance(tile_map, TaskUnionMap):  # goals per episode: the bag holds the map itself
        tile_map = tile_map.base()
    geometry = s.geometry(tile_map)
    s = replace(s, resolution=geometry.resolution)  # recorded, and the speed of a move
    obs_rng = np.random.default_rng([s.seed, 1])
    period_ns = int(round(1e9 / s.sample_rate))
    gap_ns = int(round(s.episode_gap_s * 1e9))
    data = sim.transitions
    W = tile_map.shape[1]
    truth = BagTruth(
        tile_map=tile_map.with_dynamics(_true_spec(tile_map, probs)),
        true_probs=probs,
        settings=asdict(s)
        | (
            {"episode_tasks": [int(t) for t in data.task[np.r_[0, np.flatnonzero(np.diff(data.episode)) + 1]]]}
            if tile_map.candidates and len(data)
            else {}
        )
        | {
            "speed": s.speed,
            "stay_speed": 0.5 * s.speed,
            "rejected_episodes": sim.rejected_episodes,
            "occupancy_values": occupancy_values(tile_map),
        },
        geometry=geometry,
    )
    dropped = 0
    t = T0_NS
    with BagWriter(out, compression=compression) as bag:
        hidden = bool(tile_map.candidates) and not s.goals_per_episode  # each episode's goal hidden among the candidates
        for name, (type_name, qos) in TOPICS.items():
            if name != REGIONS.name and name != (GOAL.name if hidden else GOAL_CANDIDATES.name):  # tile types are on /map itself
                bag.add_topic("/" + name, type_name, qos)
        bag.add_metadata(METADATA_NAME, truth.to_record())
        bag.write("/map", _grid(tile_map, geometry, t), log_time_ns=t)
        if hidden:
            poses = [_pose(t, geometry.frame_id, *geometry.cell_center(r, c))["pose"] for r, c, _ in tile_map.candidates]
            bag.write("/" + GOAL_CANDIDATES.name, {"header": _header(t, geometry.frame_id), "poses": poses}, log_time_ns=t)
        elif not s.goals_per_episode:  # the map's goal (with goals per episode, each episode's comes before it)
            gx, gy = geometry.cell_center(*tile_map.cell_of(int(np.argmax(tile_map.reward_of_state))))
            bag.write("/goal", _pose(t, geometry.frame_id, gx, gy), log_time_ns=t)
        t += period_ns
        for ep in range(int(data.episode.max()) + 1 if len(data) else 0):
            rows = np.flatnonzero(data.episode == ep)
            if s.goals_per_episode:  # the episode's goal, before its start marker (the task rule of core.pairing)
                gx, gy = geometry.cell_center(*s.goals_per_episode[int(data.task[rows[0]])][:2])
                bag.write("/goal", _pose(t - period_ns // 2, geometry.frame_id, gx, gy), log_time_ns=t - period_ns // 2)
            states = list(data.s[rows]) + [int(data.s_next[rows[-1]])]
            last_state = int(data.task[rows[0]]) * tile_map.n_states + states[-1]  # the episode's task's policy
            actions = list(data.a[rows]) + [int(obs_rng.choice(N_ACTIONS, p=sim.pi[last_state]))]
            bag.write("/human/episode", {"data": "start"}, log_time_ns=t - period_ns // 4)
            last = t
            n_sub = s.poses_per_step
            if n_sub > 1 and s.period_jitter > 0:  # the tracker on its own clock, the person's steps irregular
                jitter = obs_rng.uniform(1.0 - s.period_jitter, 1.0 + s.period_jitter, len(states) - 1)
                step_ns = t + np.concatenate([[0], np.cumsum(np.rint(period_ns * jitter).astype(np.int64))])
                schedule = tracker_schedule(step_ns, period_ns, n_sub)
            elif s.period_jitter > 0:  # one pose per step, each period drawn as the steps go
                schedule, ts = [], t
                for step in range(len(states)):
                    schedule.append((ts, step, 0.0))
                    ts += int(round(period_ns * obs_rng.uniform(1.0 - s.period_jitter, 1.0 + s.period_jitter)))
            else:
                schedule = [
                    (t + step * period_ns + (period_ns * sub) // n_sub, step, sub / n_sub)
                    for step in range(len(states))
                    for sub in range(n_sub if step + 1 < len(states) else 1)
                ]
            for ts, step, f in schedule:
                state, action = states[step], actions[step]
                r0, c0 = divmod(int(state), W)
                r1, c1 = divmod(int(states[step + 1]), W) if step + 1 < len(states) else (r0, c0)
                if abs(r1 - r0) + abs(c1 - c0) > 1:  # across a wrapping edge: a jump halfway
                    f = 0.0 if f < 0.5 else 1.0
                x0, y0 = geometry.cell_center(r0, c0)
                x1, y1 = geometry.cell_center(r1, c1)
                x, y = x0 + f * (x1 - x0), y0 + f * (y1 - y0)
                if s.pose_noise > 0:
                    x, y = x + float(obs_rng.normal(0.0, s.pose_noise)), y + float(obs_rng.normal(0.0, s.pose_noise))
                vx, vy = velocity_of_action(int(action), speed=s.speed)
                drop_pose, drop_action = obs_rng.random(2) < s.drop_rate
                t_action = ts + (int(round(obs_rng.uniform(-1.0, 1.0) * s.action_jitter_s * 1e9)) if s.action_jitter_s > 0 else 0)
                if not s.final_action and step + 1 == len(states):
                    drop_action = True
                elif drop_action:
                    dropped += 1
                if drop_pose:
                    dropped += 1
                else:
                    bag.write("/human/pose", _pose(ts, geometry.frame_id, x, y), log_time_ns=ts)
                if not drop_action:
                    twist = {
                        "header": _header(t_action, geometry.frame_id),
                        "twist": {"linear": {"x": vx, "y": vy, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                    }
                    bag.write("/human/action", twist, log_time_ns=t_action)
                last = ts
            bag.write("/human/episode", {"data": "end"}, log_time_ns=last + period_ns // 4)
            t = last + period_ns + gap_ns
        messages = bag.message_count
        span_ns = (bag.end_ns or T0_NS) - (bag.start_ns or T0_NS)
    return SimulationReport(Path(out), tile_map, probs, sim, messages, dropped, span_ns / 1e9)


def tracker_schedule(step_ns: np.ndarray, period_ns: int, poses_per_step: int) -> list[tuple[int, int, float]]:
    """``(stamp, step j, fraction f of the move from s_j to s_{j+1})`` of a tracker's poses:
    one every ``period_ns / poses_per_step`` from the first step's time ``step_ns[0]`` to the
    last's, the person at step j from ``step_ns[j]`` and walking on to s_{j+1} until
    ``step_ns[j + 1]``; the last step's cell is seen once, at the first pose from its time on."""
    last = int(step_ns[-1])
    out: list[tuple[int, int, float]] = []
    k = 0
    while (ts := int(step_ns[0]) + (k * period_ns) // poses_per_step) < last:
        j = int(np.searchsorted(step_ns, ts, side="right")) - 1
        out.append((ts, j, (ts - int(step_ns[j])) / float(step_ns[j + 1] - step_ns[j])))
        k += 1
    out.append((ts, len(step_ns) - 1, 0.0))
    return out
