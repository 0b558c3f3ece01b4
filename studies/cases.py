"""The cases a study script runs: each names its own files and folders, so names are unique."""

from __future__ import annotations

from collections.abc import Iterable

from casapeak.exceptions import SpecificationError

__all__ = ["unique_cases"]


def unique_cases(cases: Iterable, what: str) -> list:
    """``cases`` as a list, once their ``name`` attributes are known to be unique.

    Parameters
    ----------
    cases : iterable of objects with a ``name`` (str)
        The study's settings, plants or cases, in run order.
    what : str
        What a case is (``'setting'``, ``'plant'``, ...), for the message.

    Raises
    ------
    SpecificationError
        Where two cases share a name: their results would land in the same files.
    """
    cases = list(cases)
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        repeated = sorted({n for n in names if names.count(n) > 1})
        raise SpecificationError(f"{what} names must be unique (they name the study's files and folders); "
                                 f"{repeated} appear more than once in {names}")
    return cases
