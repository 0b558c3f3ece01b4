"""The one JSON encoder of casapeak's files: numpy arrays and scalars, complex, paths, dataclasses."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np


def to_jsonable(obj):
    """``json.dumps(..., default=to_jsonable)``: what the standard encoder does not know."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, complex):
        return {"re": obj.real, "im": obj.imag}
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")
