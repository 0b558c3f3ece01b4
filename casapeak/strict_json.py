"""The one JSON encoder of casapeak's files: numpy arrays and scalars, complex, paths, dataclasses.

Policy for numbers JSON cannot hold: every file casapeak writes is strict JSON (RFC 8259), so
NaN, Infinity and -Infinity never appear in it. :func:`dumps` writes each such value as
``null`` and, when the document is an object, adds the key :data:`NON_FINITE_KEY` with a note,
the number of values replaced and the first of their locations (``axes[0].nlp.iterates[3].t``),
so a reader knows that a ``null`` there was a NaN or an infinity and not a missing value.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NON_FINITE_KEY", "dumps", "finite", "to_jsonable"]

#: Key added to a top-level object whose non-finite numbers were written as null.
NON_FINITE_KEY = "non_finite_as_null"
#: Locations listed in the note (the count covers all of them).
MAX_LISTED = 20


def to_jsonable(obj):
    """``json.dumps(..., default=to_jsonable)``: what the standard encoder does not know.

    Parameters
    ----------
    obj : object
        What ``json`` could not encode.
    """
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


def finite(obj: Any, path: str = "", found: list[str] | None = None) -> Any:
    """A copy of ``obj`` in plain JSON types with every NaN / +-inf replaced by None.

    ``found`` (if given) receives the location of each replaced value.

    Parameters
    ----------
    obj : object
        A JSON-able structure.
    path : str
        Location of ``obj`` in the document (for the note).
    found : list of str, optional
        Collects the locations of the values replaced.
    """
    if isinstance(obj, bool) or obj is None or isinstance(obj, (str, int)):
        return obj
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        if found is not None:
            found.append(path or "$")
        return None
    if isinstance(obj, dict):
        return {str(k): finite(v, f"{path}.{k}" if path else str(k), found) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v, f"{path}[{i}]", found) for i, v in enumerate(obj)]
    return finite(to_jsonable(obj), path, found)


def dumps(obj: Any, **kwargs) -> str:
    """Strict JSON text of ``obj`` (see the module's policy); ``kwargs`` go to :func:`json.dumps`.

    Parameters
    ----------
    obj : object
        The document.
    **kwargs
        Passed to ``json.dumps``.
    """
    found: list[str] = []
    clean = finite(obj, "", found)
    if found and isinstance(clean, dict):
        clean[NON_FINITE_KEY] = {
            "note": "these values were NaN or infinite (undefined, or no finite bound) and are written as null",
            "count": len(found), "locations": found[:MAX_LISTED]}
    kwargs.pop("allow_nan", None)
    kwargs.pop("default", None)
    return json.dumps(clean, allow_nan=False, **kwargs)
