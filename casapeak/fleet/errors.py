"""Errors of the fleet runner (subclasses of casapeak's own, so the CLI maps them to exit codes)."""

from __future__ import annotations

from casapeak.exceptions import CasapeakError, InfeasibleError

__all__ = ["ClusterError", "RobustInfeasibleError"]


class ClusterError(CasapeakError, ConnectionError):
    """The Dask cluster cannot be started or reached (the message names the address)."""


class RobustInfeasibleError(InfeasibleError):
    """No one filter satisfies (20)-(22) for every training variant; ``.variants`` names the culprits.

    Parameters
    ----------
    message : str
        What failed.
    variants : list of str
        The culprit variants (empty where they could not be named), kept in ``.variants``.
    details : dict, optional
        Per-axis findings of the diagnosis, kept in ``.details``.
    """

    def __init__(self, message: str, variants: list[str], details: dict | None = None):
        super().__init__(message)
        self.variants = list(variants)
        self.details = dict(details or {})
