"""The frozen form of a validated study: read-only tables, and the behaviour every section and
the whole :class:`casapeak.config.StudyConfig` share.

The section dataclasses themselves are generated from the schema (``casapeak.config.SCHEMA``),
the one place a key's type, default, range, choices and meaning are written. Here is only what
does not depend on the keys: freezing a nested dict into tuples and :class:`FrozenTable`, thawing
it back into the plain dict that TOML and JSON take, and the read-only access every section shares
(deriving a configuration, which validates it again, is ``casapeak.config``'s).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["FrozenTable", "freeze", "thaw", "Section", "StudyConfigBase"]

_CHANGE_HINT = ("a validated study configuration cannot be changed; derive a new one with "
                "config.with_values({'section.key': value}) (validated again), or edit the raw dict before "
                "validate()")


class FrozenTable(dict):
    """A read-only table of a validated configuration (``plant.parameters``, a disturbance line).

    A ``dict`` that refuses every change, so that it is still what the JSON writer, the FMU
    worker's wire format and ``isinstance(x, dict)`` checks take, and it pickles for Dask and
    process pools (``types.MappingProxyType`` does neither). Hashable, like the tuples that
    hold a configuration's arrays.

    Parameters
    ----------
    *args, **kwargs
        As for ``dict``.
    """

    __slots__ = ()

    def _refuse(self, *args, **kwargs):
        raise TypeError(_CHANGE_HINT)

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __hash__(self):
        return hash(frozenset(self.items()))

    def __reduce__(self):
        return (FrozenTable, (dict(self),))

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def __repr__(self):
        return f"FrozenTable({dict.__repr__(self)})"


def freeze(value: Any) -> Any:
    """``value`` with every list made a tuple and every dict a :class:`FrozenTable`, deeply.

    Parameters
    ----------
    value : object
        A configuration value as read from TOML (bool, number, string, list, table).

    Returns
    -------
    object
        The same value, immutable all the way down (a new object where anything changed).
    """
    if isinstance(value, Mapping):
        return FrozenTable({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """Inverse of :func:`freeze`: plain, new ``dict`` and ``list`` objects, deeply (a section
    or a whole configuration becomes its nested dict).

    Parameters
    ----------
    value : object
        A frozen (or plain) configuration value, a :class:`Section` or a ``StudyConfig``.

    Returns
    -------
    object
        The value as TOML and JSON write it; changing it changes nothing else.
    """
    if isinstance(value, (Section, StudyConfigBase)):
        return value.to_dict()
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value


class Section:
    """Base of the generated section dataclasses (``config.plant``, ``config.grid``, ...)."""

    def to_dict(self) -> dict[str, Any]:
        """The section as a plain dict, key -> value (lists and dicts, as in the TOML)."""
        return {f.name: thaw(getattr(self, f.name)) for f in dataclasses.fields(self)}


class StudyConfigBase:
    """What :class:`casapeak.config.StudyConfig` (whose section fields are generated) has beyond
    its sections: its plain dict. No item access: a validated configuration is read by attribute."""

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The configuration as a plain nested dict ``{section: {key: value}}``.

        What ``dumps`` writes as TOML and the results folder stores; every section and key is
        present. ``StudyConfig.from_dict(c.to_dict()) == c``.
        """
        return {f.name: getattr(self, f.name).to_dict() for f in dataclasses.fields(self)}

