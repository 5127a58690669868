"""nav2 ``map_server`` map files (YAML + image), read as nav2 reads them.

The YAML keys (nav2_map_server ``loadMapYaml``)::

    image: depot.pgm          # relative to the YAML file's directory
    mode: trinary             # trinary (default) | scale | raw
    resolution: 0.05          # metres per pixel
    origin: [x, y, yaw]       # map-frame pose of the bottom-left pixel
    negate: 0                 # 1: black is free, white is occupied
    occupied_thresh: 0.65
    free_thresh: 0.25

Each pixel's ``shade`` is the mean of its colour channels on a 0..1 scale (in trinary mode
an alpha channel counts as a further channel, ``1 - alpha``), ``occ = 1 - shade``
(``shade`` if ``negate``), and the cell value is (nav2 ``loadMapFromFile``):

- trinary: 100 if ``occ > occupied_thresh``, 0 if ``occ < free_thresh``, else -1;
- scale: -1 for a transparent pixel, 100 / 0 as in trinary, else
  ``rint(100 (occ - free_thresh) / (occupied_thresh - free_thresh))``;
- raw: ``round(255 shade)`` where that is 0..100, else -1.

Arrays here are in *image* order: ``values[0]`` is the top row, as in
:class:`irld_ros.core.gridworld.TileMap`; an OccupancyGrid's ``data`` is the same rows
bottom first.  Images are decoded with Pillow; the pixel count is checked against
:data:`MAX_IMAGE_PIXELS` before any pixel is decoded, and the YAML is read within the bounds of
:mod:`irld_ros.core.bounds`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..bounds import load_yaml, read_text, shorten
from ..errors import MapError

MODES: tuple[str, ...] = ("trinary", "scale", "raw")
"""nav2 map modes."""
OCCUPIED = 100
FREE = 0
UNKNOWN = -1
MAX_IMAGE_PIXELS = 64_000_000
"""Largest map image accepted (pixels; a 8000 x 8000 image), checked from the header before decoding."""
MAX_DECODED_BYTES = 768 * 2**20
"""Largest decoded image accepted: pixels x channels x 8 bytes (its float64 channels), checked
from the header before decoding, so a small compressed file cannot take gigabytes."""


@dataclass(frozen=True)
class Nav2Map:
    """A nav2 map: per-pixel occupancy values and the map's geometry.

    Attributes:
        values: ``values[row, col]`` in -1..100 (int8), row 0 the top row of the image.
        resolution: metres per pixel.
        origin: ``(x, y, yaw)`` of the bottom-left pixel in the map frame (m, m, rad).
        mode: trinary | scale | raw.
        source: the YAML file, for messages.
    """

    values: np.ndarray
    resolution: float
    origin: tuple[float, float, float]
    mode: str
    source: str

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return (int(self.values.shape[0]), int(self.values.shape[1]))

    @property
    def occupancy_grid_data(self) -> np.ndarray:
        """The values as an OccupancyGrid's ``data`` (rows bottom first, flattened); int8 (H * W,)."""
        return self.values[::-1].reshape(-1)


def _fail(source: str, message: str) -> MapError:
    return MapError(f"{source}: {message}")


def _number(doc: dict[str, Any], key: str, source: str) -> float:
    if key not in doc:
        raise _fail(source, f"the nav2 map key {key!r} is missing")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(source, f"{key} must be a finite number, got {value!r}")
    return float(value)


def read_nav2_yaml(path: str | Path) -> dict[str, Any]:
    """The map_server YAML as checked settings: image path, mode, resolution, origin, negate,
    thresholds.  Raise MapError naming the file and the key."""
    p = Path(path)
    source = shorten(str(p))
    if not p.is_file():
        raise _fail(source, "the nav2 map YAML file does not exist")
    doc = load_yaml(read_text(p, "nav2 map YAML", MapError), source, MapError)
    if not isinstance(doc, dict):
        raise _fail(source, f"a nav2 map YAML must be a mapping, got {type(doc).__name__}")
    image = doc.get("image")
    if not isinstance(image, str) or not image:
        raise _fail(source, f"the nav2 map key 'image' must name the image file, got {image!r}")
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise _fail(source, f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    resolution = _number(doc, "resolution", source)
    if resolution <= 0:
        raise _fail(source, f"resolution must be > 0 m per pixel, got {resolution!r}")
    origin = doc.get("origin")
    if not isinstance(origin, list) or len(origin) != 3:
        raise _fail(source, f"origin must be a list [x, y, yaw], got {origin!r}")
    origin_t = tuple(_number({"origin": v}, "origin", source) for v in origin)
    free, occupied = _number(doc, "free_thresh", source), _number(doc, "occupied_thresh", source)
    if not 0.0 <= free < occupied <= 1.0:
        raise _fail(source, f"thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, got {free!r} and {occupied!r}")
    negate = doc.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise _fail(source, f"negate must be 0 or 1, got {negate!r}")
    return {
        "image": (p.parent / image) if not Path(image).is_absolute() else Path(image),
        "mode": mode,
        "resolution": resolution,
        "origin": origin_t,
        "negate": bool(negate),
        "free_thresh": free,
        "occupied_thresh": occupied,
    }


def read_image(path: Path, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Colour channels on a 0..1 scale (H, W, C) and the alpha channel (H, W) or None.

    The pixel count is checked from the header before decoding (:data:`MAX_IMAGE_PIXELS`)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            width, height = img.size
            if width * height > MAX_IMAGE_PIXELS:
                raise _fail(source, f"image {path.name!r} has {width} x {height} pixels, more than the {MAX_IMAGE_PIXELS} accepted")
            has_alpha = img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info)
            mode = "RGBA" if has_alpha else ("L" if img.mode in ("1", "L", "I;16", "I", "F") else "RGB")
            decoded = width * height * len(mode) * 8
            if decoded > MAX_DECODED_BYTES:
                raise _fail(
                    source,
                    f"image {path.name!r} ({width} x {height} pixels, {len(mode)} channels) decodes to {decoded / 2**20:.0f} MiB,"
                    f" more than the {MAX_DECODED_BYTES // 2**20} MiB accepted",
                )
            converted = img.convert(mode)
            data = np.asarray(converted, dtype=np.float64) / 255.0
    except FileNotFoundError:
        raise _fail(source, f"image {str(path)!r} does not exist") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise _fail(source, f"image {str(path)!r} cannot be read ({str(exc).splitlines()[0]})") from None
    if data.ndim == 2:
        return data[:, :, None], None
    if has_alpha:
        return data[:, :, :-1], data[:, :, -1]
    return data, None


def occupancy_values(
    channels: np.ndarray,
    alpha: np.ndarray | None,
    *,
    mode: str,
    negate: bool,
    free_thresh: float,
    occupied_thresh: float,
) -> np.ndarray:
    """Per-pixel occupancy values -1..100 (int8) by nav2's rule (module docstring)."""
    if mode == "trinary" and alpha is not None:
        channels = np.concatenate([channels, (1.0 - alpha)[:, :, None]], axis=2)
    shade = channels.mean(axis=2)
    if mode == "raw":
        percent = np.round(shade * 255.0)
        return np.where((percent >= FREE) & (percent <= OCCUPIED), percent, UNKNOWN).astype(np.int8)
    occ = shade if negate else 1.0 - shade
    out = np.full(shade.shape, UNKNOWN, dtype=np.int8)
    if mode == "scale":
        between = np.rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
        out[:] = np.clip(between, FREE, OCCUPIED).astype(np.int8)
    out[occ < free_thresh] = FREE
    out[occ > occupied_thresh] = OCCUPIED
    if mode == "scale" and alpha is not None:
        out[alpha < 1.0] = UNKNOWN
    return out


def load_nav2_map(path: str | Path) -> Nav2Map:
    """A nav2 map_server map (YAML + image) as nav2 loads it; MapError naming the file on failure."""
    meta = read_nav2_yaml(path)
    channels, alpha = read_image(meta["image"], str(path))
    values = occupancy_values(
        channels,
        alpha,
        mode=meta["mode"],
        negate=meta["negate"],
        free_thresh=meta["free_thresh"],
        occupied_thresh=meta["occupied_thresh"],
    )
    return Nav2Map(values, meta["resolution"], meta["origin"], meta["mode"], str(path))


def is_nav2_yaml(path: str | Path) -> bool:
    """Whether a YAML file is a nav2 map (has an ``image`` key) rather than an irld_ros grid map."""
    p = Path(path)
    if p.suffix.lower() not in (".yaml", ".yml") or not p.is_file():
        return False
    try:
        doc = load_yaml(read_text(p, "map YAML", MapError), str(p), MapError)
    except MapError:
        return False
    return isinstance(doc, dict) and "image" in doc and "tiles" not in doc
