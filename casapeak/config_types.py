"""The frozen form of a validated study: read-only tables, and the behaviour every section and
the whole :class:`casapeak.config.StudyConfig` share.

The section dataclasses themselves are generated from the schema (``casapeak.config.SCHEMA``),
the one place a key's type, default, range, choices and meaning are written. Here is only what
does not depend on the keys: freezing a nested dict into tuples and :class:`FrozenTable`, thawing
it back into the plain dict that TOML and JSON take, and deriving a new configuration (validated
again) from a frozen one.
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

    def __getitem__(self, key: str) -> Any:
        """TRANSITIONAL, read-only: ``section["key"]`` as ``section.key``.

        Kept only for the stage code (``casapeak/pipeline.py``, ``casapeak/verification.py``,
        ``casapeak/robust_study.py``, ``casapeak/study/``) that still reads the configuration as
        a nested dict; it goes once that code reads attributes. New code reads ``section.key``.

        Parameters
        ----------
        key : str
            A key of this section.
        """
        if key not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        """TRANSITIONAL, read-only: ``section.get("key", default)``, for the same stage code as
        :meth:`__getitem__` (every key is present in a validated section).

        Parameters
        ----------
        key : str
            A key of this section.
        default : object, optional
            Returned for a key the section does not have.
        """
        return getattr(self, key) if key in self.__dataclass_fields__ else default


class StudyConfigBase:
    """Behaviour of :class:`casapeak.config.StudyConfig` (whose section fields are generated)."""

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The configuration as a plain nested dict ``{section: {key: value}}``.

        What ``dumps`` writes as TOML and the results folder stores; every section and key is
        present. ``StudyConfig.from_dict(c.to_dict()) == c``.
        """
        return {f.name: getattr(self, f.name).to_dict() for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "config"):
        """Validate a nested dict (as read from TOML) into a configuration.

        Parameters
        ----------
        raw : mapping
            ``{section: {key: value}}``; missing sections and keys take their defaults.
        source : str, optional
            Where ``raw`` came from, the start of the error message.

        Raises
        ------
        ConfigError
            Listing every problem at once (:func:`casapeak.config.validate`).
        """
        from casapeak.config import validate

        return validate(raw, source=source)

    def with_values(self, values: Mapping[str, Any], source: str = "derived configuration"):
        """A new configuration with some values changed, validated again.

        Parameters
        ----------
        values : mapping
            ``{"section.key": value}``; a bare ``"section"`` with a table replaces the keys it
            names in that section (``{"output": {"folder": "R", "progress": False}}``).
        source : str, optional
            The start of the error message if the result is not valid.

        Returns
        -------
        StudyConfig
            The derived configuration (this one is not changed).

        Raises
        ------
        ConfigError
            Listing every problem of the result at once; an unknown section or key is reported
            with its closest known name.
        """
        from casapeak.config import validate

        raw = self.to_dict()
        for name, value in values.items():
            section, dot, key = str(name).partition(".")
            if dot:
                table = raw.setdefault(section, {})
                if isinstance(table, dict):
                    table[key] = thaw(value)
            elif isinstance(value, Mapping) and isinstance(raw.get(section), dict):
                raw[section].update(thaw(value))
            else:
                raw[section] = thaw(value)  # not a known section with a table: validate says why
        return validate(raw, source=source)

    def replace(self, **values: Any):
        """:meth:`with_values` with keyword arguments: ``config.replace(**{"grid.n": 250})``.

        Parameters
        ----------
        **values
            ``"section.key"`` (or ``"section"``) -> new value.
        """
        return self.with_values(values)

    def __getitem__(self, section: str) -> Section:
        """TRANSITIONAL, read-only: ``config["section"]`` as ``config.section``.

        Kept only for the stage code (``casapeak/pipeline.py``, ``casapeak/verification.py``,
        ``casapeak/robust_study.py``, ``casapeak/study/``) that still reads the configuration as
        a nested dict; it goes once that code reads attributes. New code reads
        ``config.section.key``.

        Parameters
        ----------
        section : str
            A section of the configuration.
        """
        if section not in self.__dataclass_fields__:
            raise KeyError(section)
        return getattr(self, section)
