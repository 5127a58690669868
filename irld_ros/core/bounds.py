"""The size bounds of every user input, and the helpers that enforce them.

Every map (YAML file, bag record, OccupancyGrid), bag metadata text and intended velocity
a user can hand to irld_ros is checked against these bounds *before* any per-cell or
per-node work, so a small input cannot make the node or the CLI run out of memory or
time.  What exceeds a bound is refused with one sentence naming the value and the bound
(a :class:`~irld_ros.core.errors.MapError` or :class:`~irld_ros.core.errors.BagError`).

YAML is read only through :func:`load_yaml`: a first pass over the parser's events
counts nodes (aliases counted at their full expansion), nesting depth and self-reference,
and only a document within the bounds is composed and constructed (``yaml.safe_load``
rules, libyaml when available).  User strings echoed in messages go through
:func:`short_repr`, so a 50 MB name never reaches a log line or a diagnostics message.
"""

from __future__ import annotations

import os
import reprlib
import stat
from pathlib import Path
from typing import Any

import yaml

from .errors import IRLDError

MAX_CELLS = 4_000_000
"""Most cells H * W of a map (2000 x 2000).

A map at the bound loads in well under a second from a ``tiles`` file or an
OccupancyGrid; its dense model arrays (five successors per state, int64) take 160 MB.
"""

MAX_TILE_TYPES = 256
"""Most tile types K of a map: every value an int8 OccupancyGrid cell can hold."""

MAX_NAME_CHARS = 256
"""Longest map name or tile-type name (characters)."""

MAX_YAML_BYTES = 64 * 1024 * 1024
"""Largest YAML text read from a user (map file, bag ``metadata.yaml``, bag metadata record)."""

MAX_YAML_NODES = 1_100_000
"""Most YAML nodes (scalars, sequences, mappings, aliases at their full expansion) in one
document: a per-cell ``rewards`` list of a 1000 x 1000 map and the rest of its file.
Larger maps give their rewards as ``goals``."""

MAX_YAML_ALIAS_NODES = 10_000
"""Most nodes that aliases (``*name``) may add by repeating their anchors ("billion laughs")."""

MAX_YAML_DEPTH = 32
"""Deepest nesting of YAML sequences and mappings."""

MAX_SPEED = 1_000.0
"""m/s: an intended velocity faster than this is not a person's and is refused like a non-finite one."""

MAX_ECHO_CHARS = 120
"""Longest rendering of a user value inside an error, log or diagnostics message."""

MAX_MESSAGE_CHARS = 500
"""Longest error sentence the node copies into a log line or a diagnostics value."""

_ECHO = reprlib.Repr()
_ECHO.maxstring = MAX_ECHO_CHARS
_ECHO.maxother = MAX_ECHO_CHARS
_ECHO.maxlist = _ECHO.maxtuple = _ECHO.maxdict = _ECHO.maxset = 6
_ECHO.maxlevel = 3


def short_repr(value: Any) -> str:
    """``repr(value)`` cut to about :data:`MAX_ECHO_CHARS`, in time and memory bounded by that.

    A long string keeps its start and end and says how long it is:
    ``'aaaa...aaaa' (50000000 characters)``.
    """
    text = _ECHO.repr(value)
    if len(text) > MAX_ECHO_CHARS + 20:
        text = text[: MAX_ECHO_CHARS // 2] + "..." + text[-MAX_ECHO_CHARS // 2 :]
    if isinstance(value, str) and len(value) > MAX_ECHO_CHARS:
        text += f" ({len(value)} characters)"
    return text


def shorten(text: str, limit: int = MAX_ECHO_CHARS) -> str:
    """A user string for a message: itself if at most ``limit`` characters, else its start,
    ``...`` and its length."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[: limit - 3]}... ({len(text)} characters)"


def check_cells(height: int, width: int, what: str, error: type[IRLDError]) -> None:
    """Refuse an H x W grid with fewer than one or more than :data:`MAX_CELLS` cells."""
    if height < 1 or width < 1:
        raise error(f"{what} is empty ({height} x {width} cells)")
    if height * width > MAX_CELLS:
        raise error(f"{what} has {height} x {width} = {height * width} cells, more than the bound of {MAX_CELLS}")


def check_name(name: str, what: str, error: type[IRLDError]) -> None:
    """Refuse an empty name or one longer than :data:`MAX_NAME_CHARS`."""
    if not name:
        raise error(f"{what} is empty")
    if len(name) > MAX_NAME_CHARS:
        raise error(f"{what} {short_repr(name)} is longer than the bound of {MAX_NAME_CHARS} characters")


def read_text(path: str | Path, what: str, error: type[IRLDError]) -> str:
    """The UTF-8 text of a regular user file of at most :data:`MAX_YAML_BYTES`, or one sentence
    why not (a FIFO, device or socket is refused before it is opened, so it cannot block)."""
    name = shorten(str(path))
    chunks: list[bytes] = []
    size = 0
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise error(f"{what} {name!r} is not a regular file (a directory, FIFO, device or socket)")
        with open(path, "rb") as fh:
            while size <= MAX_YAML_BYTES and (chunk := fh.read(1 << 20)):
                chunks.append(chunk)
                size += len(chunk)
    except OSError as exc:
        raise error(f"cannot read {what} {name!r}: {exc.strerror or exc}") from None
    if size > MAX_YAML_BYTES:
        raise error(f"{what} {name!r} is larger than the bound of {MAX_YAML_BYTES} bytes")
    data = b"".join(chunks)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {name!r} is not UTF-8 text (byte {data[exc.start]:#04x} at offset {exc.start})") from None


_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _check_events(loader: Any, source: str, error: type[IRLDError]) -> None:
    """One pass over the parser's events: node count (aliases at full expansion), depth, self-reference."""
    nodes = 0
    alias_nodes = 0
    sizes: dict[str, int] = {}  # anchor -> expanded node count of its node
    open_: list[tuple[str | None, int]] = []  # (anchor, node count at its start) of each open collection
    while loader.check_event():
        event = loader.get_event()
        if isinstance(event, (yaml.ScalarEvent, yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            nodes += 1
            if isinstance(event, yaml.ScalarEvent):
                if event.anchor is not None:
                    sizes[event.anchor] = 1
            else:
                open_.append((event.anchor, nodes))
                if len(open_) > MAX_YAML_DEPTH:
                    raise error(f"{source}: YAML nested deeper than the bound of {MAX_YAML_DEPTH} levels")
        elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
            anchor, start = open_.pop()
            if anchor is not None:
                sizes[anchor] = nodes - start + 1
        elif isinstance(event, yaml.AliasEvent):
            if any(anchor == event.anchor for anchor, _ in open_):
                raise error(f"{source}: YAML alias *{shorten(event.anchor)} refers to a node that contains it")
            size = sizes.get(event.anchor, 1)
            nodes += size
            alias_nodes += size
            if alias_nodes > MAX_YAML_ALIAS_NODES:
                raise error(f"{source}: YAML aliases expand to more than the bound of {MAX_YAML_ALIAS_NODES} nodes")
        if nodes > MAX_YAML_NODES:
            raise error(f"{source}: YAML has more than the bound of {MAX_YAML_NODES} nodes")


def load_yaml(text: str, source: str, error: type[IRLDError]) -> Any:
    """``yaml.safe_load(text)`` for user input, within :data:`MAX_YAML_BYTES`, :data:`MAX_YAML_NODES`,
    :data:`MAX_YAML_ALIAS_NODES` and :data:`MAX_YAML_DEPTH`.

    Raises:
        error: (an IRLDError subclass) naming ``source`` and the bound exceeded or the
            first YAML syntax error.
    """
    source = shorten(source)
    if len(text) > MAX_YAML_BYTES:
        raise error(f"{source}: YAML text of {len(text)} characters is larger than the bound of {MAX_YAML_BYTES}")
    try:
        loader = _LOADER(text)
        try:
            _check_events(loader, source, error)
        finally:
            loader.dispose()
        loader = _LOADER(text)
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        raise error(f"{source} is not valid YAML: {shorten(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)}") from None
    except RecursionError:
        raise error(f"{source}: YAML nested deeper than the bound of {MAX_YAML_DEPTH} levels") from None
