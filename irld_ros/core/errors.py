"""The one exception module of irld_ros.

Every error a user can cause is an :class:`IRLDError` whose message is one sentence
naming the bad input, the value received and the value expected.  They subclass
``ValueError`` so callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations


class IRLDError(ValueError):
    """Base class of every user-facing error in irld_ros."""


class MapError(IRLDError):
    """A map (YAML file, generator arguments or OccupancyGrid) is malformed."""


class MissingGoalError(MapError):
    """A map that takes its goal from outside (a bare nav2 map, a building map without
    ``goals``) was given none: the CLI's ``--goal X,Y``, the node's ``goal`` topic."""


class ParameterError(IRLDError):
    """A model or estimator parameter is outside its valid range."""


class DemonstrationError(IRLDError):
    """Demonstrations are inconsistent with the map or the outcome set."""


class BagError(IRLDError):
    """A bag cannot be read or written as requested."""


class StateDirError(IRLDError):
    """The node's state directory cannot be used (not a real directory of this user, not
    writable, locked by another node, or a file in it cannot be set aside)."""


class QueryError(IRLDError):
    """A query to the node (``~/get_capability``, ``~/evaluate_path``) cannot be answered as
    asked: another frame, a point off the map, an empty or broken path, a NaN."""


class FleetError(IRLDError):
    """Fleet work (:mod:`irld_ros.experiments.fleet`) could not run as asked: a Dask
    scheduler that cannot be reached, workers that do not come, or tasks that failed."""
