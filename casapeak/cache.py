"""Where casapeak keeps files it builds once and reuses (the compiled sample loop).

``$CASAPEAK_CACHE`` if set, else ``~/.cache/casapeak``. An isolated FMU worker runs with its own
``HOME``; the caller passes it this folder (read-only there: the worker writes only below its
own folder).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir"]


def cache_dir() -> Path:
    """The cache folder (not created here)."""
    root = os.environ.get("CASAPEAK_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "casapeak")
    return Path(root)
