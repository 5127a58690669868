"""Results written as JSON, atomically: a reader never sees a partial file.

The file is written to a ``.<name>.part`` sibling and renamed over ``path`` only when
complete (``os.replace``); on failure the partial file is removed and ``path`` keeps its
old content.  Used by ``irld-ros estimate --out`` and every experiment's ``results.json``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np


def json_ready(obj: Any) -> Any:
    """``obj`` with every float that is not finite (a std not computed, an unknown beta) as
    ``None`` (JSON ``null``) and numpy arrays and scalars as lists and numbers: Python's
    ``json`` would write NaN and Infinity, which are not JSON and which strict readers
    (JavaScript, jq, most other languages' parsers) refuse.  Readers take ``null`` back as
    NaN (``float_or_nan``; ``np.array(..., dtype=float)`` does so itself)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def float_or_nan(value: Any) -> float:
    """A float read back from JSON that :func:`json_ready` wrote: ``null`` is NaN."""
    return float("nan") if value is None else float(value)


def write_json(path: str | Path, obj: Any, *, compact: bool = False) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (indented, or ``compact`` without
    whitespace), strict JSON (:func:`json_ready`: numpy values as numbers, a float that is
    not finite as ``null``).  The path written."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    obj = json_ready(obj)
    text = json.dumps(obj, separators=(",", ":"), allow_nan=False) if compact else json.dumps(obj, indent=1, allow_nan=False, default=float)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
