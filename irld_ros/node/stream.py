"""One stream of a person's messages -> transitions: admission, pairing, episodes, tasks.

:class:`SampleStream` is the one path from the values of a pose, an action or an episode
command to the transitions (s, a, s') they make, on one map.  The estimator node feeds
it from its subscriptions (:class:`~irld_ros.node.ingest.Ingest`) and the bag reader from
a bag's messages in log-time order (:func:`~irld_ros.bags.demonstrations.read_demonstrations`),
so a bag read offline and the same bag replayed into the node give the same transitions
and the same rejection counts.

Admission of a sample, in this order (the first check that fails counts its reason of
:mod:`irld_ros.core.rejections`):

1. ``header.frame_id`` is the map's frame (``wrong_frame_id``);
2. the stamp is not more than ``max_future`` ahead of the clock (``stamp_in_future``;
   only where there is a clock: the node's, not a bag's);
3. every float64 of the message is finite: a pose's position and orientation (7 values),
   a twist's linear and angular velocity (6) (``pose_not_finite``, ``action_not_finite``;
   an intended speed above :data:`~irld_ros.core.bounds.MAX_SPEED` too);
4. a pose lies on the grid (``pose_off_map``; with the observation model on a wrapping
   map a pose just off the grid is taken into it).

Admitted samples then follow rules 1-5 of :mod:`irld_ros.core.pairing` (pairing by stamp,
steps, episodes, commands by publication time, tasks).  Stamps and clocks are integer
nanoseconds; "published" is the DDS source timestamp in the node and the message's
position in log-time order in a bag.  No rclpy.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

from ..core.bounds import short_repr
from ..core.geometry import GridGeometry, action_of_velocity
from ..core.gridworld import TileMap, successors
from ..core.observation import pose_std_of_covariance
from ..core.pairing import EpisodeAssembler, ObservedPose, PairedSample, PairingSettings, SamplePairer, Transition
from ..core.rejections import ACTION_NOT_FINITE, IN_FUTURE, POSE_NOT_FINITE, POSE_OFF_MAP, WRONG_FRAME

POSE_VALUES = 7
"""Float64 fields of a pose: position x, y, z, orientation x, y, z, w."""
POSE_WITH_COVARIANCE_VALUES = POSE_VALUES + 36
"""Float64 fields of a pose with covariance: the pose, then its row-major 6 x 6 covariance
(x, y, z, rot x, rot y, rot z), so the x and y variances are the 8th and 15th values."""
TWIST_VALUES = 6
"""Float64 fields of a twist: linear x, y, z, angular x, y, z."""


class SampleStream:
    """Samples of one person on one map -> accepted transitions, with every refusal counted.

    Args:
        tile_map, geometry: the map and where its grid lies in the map frame.
        settings: the pairing settings (tolerance, gap, step period, stay speed, ...).
        rejected: counts by reason (shared with the caller).
        observation_model: poses are noisy observations of hidden cells: steps are kept
            whatever their nearest cells (no impossible-move splits) and a pose just off
            a wrapping map is taken into it.
        next_episode: id of the first episode opened.
        max_future_ns: a sample stamped more than this ahead of ``now_ns`` is refused
            (None: no such check).

    Attributes:
        details: reason -> what the latest input refused for it had (for a log line).
        episodes_ended: episodes ended so far (by a command, a gap or an impossible move).
    """

    def __init__(
        self,
        tile_map: TileMap,
        geometry: GridGeometry,
        settings: PairingSettings,
        *,
        rejected: Counter[str],
        observation_model: bool = False,
        next_episode: int = 0,
        max_future_ns: int | None = None,
    ) -> None:
        self.tile_map, self.geometry, self.rejected = tile_map, geometry, rejected
        self.details: dict[str, str] = {}
        self.episodes_ended = 0
        self._pairer = SamplePairer(settings, rejected=rejected)
        self._assembler = EpisodeAssembler(
            successors(tile_map), settings, rejected=rejected, next_episode=next_episode, check_moves=not observation_model
        )
        self.configure(settings, observation_model=observation_model, max_future_ns=max_future_ns)

    def configure(self, settings: PairingSettings, *, observation_model: bool, max_future_ns: int | None) -> None:
        """New settings; they apply to the next message."""
        self.settings, self.observation_model, self.max_future_ns = settings, observation_model, max_future_ns
        self._pairer.configure(settings)
        self._assembler.configure(settings)
        self._assembler.check_moves = not observation_model

    # ------------------------------------------------------------ state

    @property
    def pending(self) -> tuple[int, int]:
        """(poses, actions) waiting for their partner."""
        return self._pairer.pending

    @property
    def paired(self) -> int:
        """Samples paired so far."""
        return self._pairer.paired

    @property
    def episodes_seen(self) -> int:
        """Episodes opened so far."""
        return self._assembler.episodes_seen

    @property
    def gap_splits(self) -> int:
        """Episodes ended by a time gap (or a step with no sample)."""
        return self._assembler.gap_splits

    @property
    def in_episode(self) -> bool:
        """A sample of an open episode is held."""
        return self._assembler.in_episode

    @property
    def has_held_commands(self) -> bool:
        """Episode commands wait for the samples published after them."""
        return self._assembler.held_commands > 0

    @property
    def task(self) -> int:
        """The task of the episodes that begin from now on (rule 5 of :mod:`irld_ros.core.pairing`)."""
        return self._assembler.task

    @task.setter
    def task(self, task: int) -> None:
        self._assembler.task = int(task)

    def restart(self) -> None:
        """Forget every waiting sample, held command and the open episode (after a reset)."""
        self._pairer.clear()
        self._assembler.restart()

    # ------------------------------------------------------------ samples

    def pose(self, frame_id: str, stamp_ns: int, values: Sequence[float], published: int, *, now_ns: int | None = None) -> list[Transition]:
        """A pose (``values``: :data:`POSE_VALUES` float64, or :data:`POSE_WITH_COVARIANCE_VALUES`
        with its covariance, whose x and y variances give the pose's standard deviation,
        :func:`~irld_ros.core.observation.pose_std_of_covariance`); the transitions it
        completes (none if refused, counted)."""
        if not self._admitted(frame_id, stamp_ns, now_ns):
            return []
        std = math.nan  # not known: the observation model's pose_noise_std
        if len(values) == POSE_WITH_COVARIANCE_VALUES:
            std = pose_std_of_covariance(float(values[POSE_VALUES]), float(values[POSE_VALUES + 7]))
            values = values[:POSE_VALUES]
        if len(values) != POSE_VALUES or not all(math.isfinite(v) for v in values):
            self.rejected[POSE_NOT_FINITE] += 1
            return []
        x, y = float(values[0]), float(values[1])
        cell = self.geometry.cell_of(x, y, wrap=self.observation_model and self.tile_map.wrap)
        if cell is None:
            self.rejected[POSE_OFF_MAP] += 1
            return []
        state = self.tile_map.state_of(*cell)
        return self._assemble(self._pairer.add_pose(stamp_ns, state, published, ObservedPose(x, y, std)))

    def action(
        self, frame_id: str, stamp_ns: int, values: Sequence[float], published: int, *, now_ns: int | None = None
    ) -> list[Transition]:
        """An intended velocity (``values``: :data:`TWIST_VALUES` float64, map frame); the
        transitions it completes (none if refused, counted)."""
        if not self._admitted(frame_id, stamp_ns, now_ns):
            return []
        finite = len(values) == TWIST_VALUES and all(math.isfinite(v) for v in values)
        action = action_of_velocity(float(values[0]), float(values[1]), stay_speed=self.settings.stay_speed) if finite else None
        if action is None:
            self.rejected[ACTION_NOT_FINITE] += 1
            return []
        return self._assemble(self._pairer.add_action(stamp_ns, action, published))

    def hold_command(self, text: str, published: int) -> bool:
        """An episode command (rule 4), held until the first sample published after it; False
        (and counted) if it is neither "start" nor "end"."""
        return self._assembler.command(text, published)

    def apply_held_commands(self, before: int | None = None) -> list[Transition]:
        """Apply the held commands published before ``before`` (all if None): the poses
        published before the newest of them no longer wait for their action; the
        transitions that completes."""
        newest = self._assembler.newest_held(before)
        out = self._assemble(self._pairer.release(newest)) if newest is not None else []
        self.episodes_ended += self._assembler.apply_commands(before)
        return out

    def flush(self) -> list[Transition]:
        """The streams ended: the poses still waiting, unpaired; the transitions they complete."""
        return self._assemble(self._pairer.flush())

    def _admitted(self, frame_id: str, stamp_ns: int, now_ns: int | None) -> bool:
        if frame_id != self.geometry.frame_id:
            self.rejected[WRONG_FRAME] += 1
            self.details[WRONG_FRAME] = f"frame_id {short_repr(frame_id)}, expected {self.geometry.frame_id!r}"
            return False
        if now_ns is not None and self.max_future_ns is not None and stamp_ns > now_ns + self.max_future_ns:
            self.rejected[IN_FUTURE] += 1
            return False
        return True

    def _assemble(self, samples: list[PairedSample]) -> list[Transition]:
        out = []
        for sample in samples:
            transition, ended = self._assembler.add(sample)
            self.episodes_ended += ended
            if transition is not None:
                out.append(transition)
        return out
