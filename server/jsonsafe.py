"""One way to make values JSON-safe for the snapshots, records, experiment files and command logs."""

from __future__ import annotations

import math
from typing import Any


def json_safe(x: Any) -> Any:
    """Dicts (keys as str), lists/tuples (as lists), numpy arrays and scalars become plain JSON values;
    NaN and infinities become None; anything else that is not a JSON type becomes a float if it can,
    else its str."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, str | int | bool) or x is None:
        return x
    tolist = getattr(x, "tolist", None)  # numpy arrays and scalars
    if tolist is not None:
        return json_safe(tolist())
    try:
        return json_safe(float(x))
    except (TypeError, ValueError):
        return str(x)
