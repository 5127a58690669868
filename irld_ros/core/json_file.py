"""Results written as JSON, atomically: a reader never sees a partial file.

The file is written to a ``.<name>.part`` sibling and renamed over ``path`` only when
complete (``os.replace``); on failure the partial file is removed and ``path`` keeps its
old content.  Used by ``irld-ros estimate --out`` and every experiment's ``results.json``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_json(path: str | Path, obj: Any, *, compact: bool = False) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (indented, or ``compact`` without
    whitespace); numpy scalars are written as floats.  The path written."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    text = json.dumps(obj, separators=(",", ":")) if compact else json.dumps(obj, indent=1, default=float)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
