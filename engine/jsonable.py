"""Plain, strict JSON values from what the engine produces: NaN and
infinities become None, numpy scalars and arrays Python numbers and lists,
pydantic models their dump.  Metadata, events, file facts and API answers
all go through this one function."""
from __future__ import annotations

import math
from typing import Any

import numpy as np


def jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if x is None or isinstance(x, (str, bool, int)):
        return x
    if hasattr(x, "model_dump"):
        return jsonable(x.model_dump())
    return str(x)
