"""Versions of the packages a result depends on, recorded with every result (results keep their
provenance: CONTRIBUTING.md, conventions)."""

from __future__ import annotations

import platform
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version

__all__ = ["PACKAGES", "package_versions"]

#: The packages whose versions a result records by default (the numerical stack and the FMU layer).
PACKAGES = ("numpy", "scipy", "casadi", "cvxpy", "clarabel", "fmpy", "control", "casapeak")


def package_versions(packages: Sequence[str] = PACKAGES) -> dict[str, str | None]:
    """``{"python": ..., package: version}``, read from the installed distributions (no imports).

    Parameters
    ----------
    packages : sequence of str
        Distribution names; one that is not installed maps to None. ``"casapeak"`` reads
        ``casapeak.__version__`` (which a source checkout without metadata also has).
    """
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in packages:
        if name == "casapeak":
            from casapeak import __version__

            out[name] = __version__
            continue
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out
