"""Errors of the fleet runner (subclasses of casapeak's own, so the CLI maps them to exit codes)."""

from __future__ import annotations

from casapeak.exceptions import CasapeakError, RobustInfeasibleError  # noqa: F401 - the fleet's errors in one place

__all__ = ["ClusterError", "RobustInfeasibleError"]


class ClusterError(CasapeakError, ConnectionError):
    """The Dask cluster cannot be started or reached (the message names the address)."""
