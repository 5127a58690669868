"""Flag types of ``irld-ros`` and the benchmark scripts: a bad value is one sentence and exit 2.

Every numeric, list and path flag parses through one of these types, so argparse rejects
a bad value before any work starts.  Ranges are checked by
:func:`irld_ros.core.config.check_value`, the rule of the estimator settings, and a flag
that sets an :class:`~irld_ros.core.config.EstimatorConfig` field takes its range from
that field (:func:`config_number`).  Rules that tie several settings together stay in
the settings classes' ``validate``, which each command calls before its work.

:class:`OneLineParser` prints a parse error as one line, ``PROG: error: SENTENCE.``
(no usage block); ``irld_ros.cli.main`` prints the errors of a running command the same way.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.bounds import shorten
from ..core.config import check_value, field_info
from ..core.errors import IRLDError, MissingGoalError, ParameterError

MAX_PATH_CHARS = 4096
"""Longest path a path flag accepts (PATH_MAX of Linux)."""


def sentence(message: object) -> str:
    """``message`` on one line, ending in a full stop."""
    text = " ".join(str(message).split())
    return text if text.endswith((".", "!", "?")) else text + "."


def exists(path: Path) -> bool:
    """``path.exists()``, False for a name the file system cannot hold (too long, a NUL byte)."""
    try:
        return path.exists()
    except (OSError, ValueError):
        return False


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one sentence on stderr and exit code 2.

    Subparsers made by ``add_subparsers`` are of the same class.
    """

    def error(self, message: str) -> Any:  # argparse's signature: NoReturn
        """Print ``PROG: error: MESSAGE.`` and exit with code 2."""
        self.exit(2, f"{self.prog}: error: {sentence(message)}\n")


class Number:
    """argparse type: an integer or a finite number within a range (``check_value``'s rule).

    ``name`` is the setting's name in the message; ``allow_inf`` also accepts ``inf``
    (e.g. a replay rate: as fast as possible).
    """

    def __init__(
        self,
        name: str,
        *,
        integer: bool = False,
        lo: float | None = None,
        hi: float | None = None,
        open_lo: bool = False,
        open_hi: bool = False,
        allow_inf: bool = False,
    ) -> None:
        self.name = name
        self.integer = integer
        self.allow_inf = allow_inf
        self.info = {"default": 0 if integer else 0.0, "lo": lo, "hi": hi, "open_lo": open_lo, "open_hi": open_hi}
        self.__name__ = "integer" if integer else "number"

    def __call__(self, text: str) -> int | float:
        """The value of ``text``; ArgumentTypeError with one sentence when it is out of range."""
        try:
            value: int | float = int(text) if self.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{self.name} must be {'an integer' if self.integer else 'a number'}, got {text!r}") from None
        if self.allow_inf and value == math.inf:
            return value
        try:
            check_value(self.name, value, self.info)
        except IRLDError as exc:
            message = str(exc).replace(" must be ", " must be an integer ", 1) if self.integer else str(exc)
            raise argparse.ArgumentTypeError(message) from None
        return value

    def __repr__(self) -> str:
        return f"Number({self.name!r})"


def count(name: str, lo: int = 1) -> Number:
    """An integer >= ``lo`` (seeds, episodes, folds ...)."""
    return Number(name, integer=True, lo=lo)


def config_number(name: str) -> Number:
    """The type of a flag that sets EstimatorConfig field ``name``: that field's range."""
    info = field_info(name)
    return Number(
        name,
        integer=isinstance(info["default"], int) and not isinstance(info["default"], bool),
        lo=info.get("lo"),
        hi=info.get("hi"),
        open_lo=bool(info.get("open_lo")),
        open_hi=bool(info.get("open_hi")),
    )


def _items(text: str, what: str) -> list[str]:
    """The comma-separated items of ``text``; ArgumentTypeError for an empty list or item."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"give at least one {what}, got {text!r}")
    items = [item.strip() for item in text.split(",")]
    if not all(items):
        raise argparse.ArgumentTypeError(f"{what} list {text!r} has an empty item")
    return items


class NumberList:
    """argparse type: comma-separated numbers, each checked by ``item`` -> a tuple."""

    def __init__(self, item: Number, what: str) -> None:
        self.item = item
        self.what = what
        self.__name__ = "number list"

    def __call__(self, text: str) -> tuple[float, ...]:
        """``"0.1, 1"`` -> ``(0.1, 1.0)``."""
        values = []
        for item in _items(text, self.what):
            try:
                float(item)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{self.what} {item!r} is not a number") from None
            values.append(float(self.item(item)))
        return tuple(values)

    def __repr__(self) -> str:
        return f"NumberList({self.what!r})"


class NameList:
    """argparse type: comma-separated names, each one of ``choices`` (or, with ``pattern``, any
    name it accepts: it raises ParameterError for the others) -> a tuple."""

    def __init__(self, choices: tuple[str, ...], what: str, pattern: Callable[[str], object] | None = None) -> None:
        self.choices = tuple(choices)
        self.what = what
        self.pattern = pattern
        self.__name__ = "name list"

    def __call__(self, text: str) -> tuple[str, ...]:
        """``"mle, ed"`` -> ``("mle", "ed")``."""
        items = _items(text, self.what)
        for item in items:
            if item in self.choices:
                continue
            if self.pattern is not None:
                try:
                    self.pattern(item)
                    continue
                except ParameterError as exc:
                    raise argparse.ArgumentTypeError(str(exc)) from None
            raise argparse.ArgumentTypeError(f"unknown {self.what} {item!r}; expected one of {', '.join(self.choices)}")
        return tuple(items)

    def __repr__(self) -> str:
        return f"NameList({self.what!r})"


class InputPath:
    """argparse type: a file or directory that exists -> a Path."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.__name__ = "path"

    def __call__(self, text: str) -> Path:
        """``Path(text)``; ArgumentTypeError when nothing is there."""
        path = Path(text)
        if not text or not exists(path):
            raise argparse.ArgumentTypeError(f"{self.what} {shorten(text)!r} does not exist")
        return path


class OutputPath:
    """argparse type: a path that can be written -> a Path.

    ``parents=False``: its directory must exist already; ``parents=True``: the nearest
    existing ancestor must be a directory (the command creates the rest).  ``is_file``:
    the path names a file, so it must not be an existing directory.
    """

    def __init__(self, what: str, *, parents: bool = True, is_file: bool = False) -> None:
        self.what = what
        self.parents = parents
        self.is_file = is_file
        self.__name__ = "path"

    def __call__(self, text: str) -> Path:
        """``Path(text)``; ArgumentTypeError when it cannot be written."""
        path = Path(text)
        if not text:
            raise argparse.ArgumentTypeError(f"{self.what} path must not be empty")
        if len(text) > MAX_PATH_CHARS:
            raise argparse.ArgumentTypeError(f"cannot write {self.what} {shorten(text)!r}: a path of {len(text)} characters is too long")
        if self.is_file and exists(path) and path.is_dir():
            raise argparse.ArgumentTypeError(f"cannot write {self.what} {text!r}: it is a directory")
        ancestor = path.absolute()
        while not exists(ancestor) and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if ancestor != path.absolute() and not ancestor.is_dir():
            raise argparse.ArgumentTypeError(f"cannot write {self.what} {text!r}: {str(ancestor)!r} is not a directory")
        if not self.parents and not path.absolute().parent.is_dir():
            raise argparse.ArgumentTypeError(f"cannot write {text!r}: directory {str(path.parent)!r} does not exist")
        return path


class MapSpec:
    """argparse type: a built-in map name or a map YAML file that loads (a string)."""

    __name__ = "map"

    def __call__(self, text: str) -> str:
        """``text`` itself; ArgumentTypeError when it names no map or the file is not a valid map."""
        from ..core.maps.load import load_map
        from ..core.scenarios import BUILTIN_MAPS

        if text in BUILTIN_MAPS:
            return text
        if not exists(Path(text)):
            raise argparse.ArgumentTypeError(
                f"unknown map {shorten(text)!r}: give one of {', '.join(BUILTIN_MAPS)} or the path of an existing map YAML file"
            )
        try:
            load_map(text)
        except MissingGoalError:
            pass  # a nav2 map: its goal comes from --goal, checked when the command runs
        except IRLDError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        except OSError as exc:
            raise argparse.ArgumentTypeError(f"cannot read map {text!r}: {exc.strerror}") from None
        return text


class TopicName:
    """argparse type: a valid ROS 2 topic name (rclpy's own check), as given.

    ``namespace``: a topic namespace such as ``/estimator/`` (slashes around it are
    optional, ``''`` = none).
    """

    def __init__(self, *, namespace: bool = False) -> None:
        self.namespace = namespace
        self.__name__ = "namespace" if namespace else "topic"

    def __call__(self, text: str) -> str:
        """``text`` itself; ArgumentTypeError naming what is wrong with it."""
        from rclpy.exceptions import InvalidTopicNameException
        from rclpy.validate_topic_name import validate_topic_name

        if self.namespace and text == "":
            return text
        name = "/" + text.strip("/") if self.namespace else text
        try:
            if name == "/":
                raise InvalidTopicNameException(name, "a namespace must name at least one level", 0)
            validate_topic_name(name)
        except InvalidTopicNameException as exc:
            reason = str(exc).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
            raise argparse.ArgumentTypeError(f"{shorten(text)!r} is not a ROS {self.__name__}: {reason}") from None
        return text


class Remapping:
    """argparse type: ``FROM:=TO``, checked by the replay's own :func:`~irld_ros.ros.replay.parse_remaps`."""

    __name__ = "remapping"

    def __call__(self, text: str) -> str:
        """``text`` itself; ArgumentTypeError when it is not of the form from:=to."""
        from ..ros.replay import parse_remaps

        try:
            parse_remaps([text])
        except IRLDError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text


class Parsed:
    """argparse type: ``parse(text)``, a parser of the core whose IRLDError becomes the one sentence.

    ``bad`` lists values it refuses, which the CLI contract test feeds it.
    """

    def __init__(self, parse: Any, *, name: str, bad: tuple[str, ...]) -> None:
        self.parse = parse
        self.bad = tuple(bad)
        self.__name__ = name

    def __call__(self, text: str) -> Any:
        """``parse(text)``; ArgumentTypeError with its sentence when it refuses ``text``."""
        try:
            return self.parse(text)
        except IRLDError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    def __repr__(self) -> str:
        return f"Parsed({self.__name__!r})"


def add_fleet_flags(parser: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS`` and ``--workers N``: where fleet work runs (:func:`irld_ros.experiments.fleet.fleet_map`)."""
    from ..experiments.fleet import scheduler_address

    parser.add_argument(
        "--scheduler",
        type=Parsed(scheduler_address, name="scheduler address", bad=("", "tcp://", "host", "host:port", "a b:8786", "http://host:8786")),
        default=None,
        help="address of a running Dask scheduler (tcp://HOST:PORT, `dask scheduler`) to run on"
        " (default: a LocalCluster on this machine, started for the command)",
    )
    parser.add_argument(
        "--workers",
        type=count("workers", lo=0),
        default=None,
        help="LocalCluster worker processes, one thread each (default: one per core); with --scheduler, wait until"
        " that many workers are connected; 0 = in this process, no cluster",
    )


TYPES = (Number, NumberList, NameList, InputPath, OutputPath, MapSpec, TopicName, Remapping, Parsed)
"""Every flag type of this module (the CLI contract test requires one of them for any typed flag)."""
