"""One way to make values JSON-safe for the snapshots, records, experiment files and command logs."""

from __future__ import annotations

import json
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


def strict_dumps(x: Any) -> str:
    """``x`` as strict JSON text (RFC 8259): never ``NaN`` or ``Infinity``, which Python's ``json``
    writes by default and no other JSON parser reads; a non-finite number becomes ``null``."""
    return json.dumps(json_safe(x), allow_nan=False, separators=(",", ":"), ensure_ascii=False)
