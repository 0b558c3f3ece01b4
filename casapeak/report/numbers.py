"""One number formatter for every table, caption and legend of a report.

A reader compares numbers across a page: the same quantity must be written the same way
everywhere (``f0 = 6.665 Hz`` in the summary, the tables and the captions), with its unit, with
as many significant digits as it deserves, and never as ``-0.00`` or ``0.30000000000000004``.

:func:`number` writes a value with at most ``digits`` significant digits (default 4; trailing
zeros dropped) in plain notation from 1e-3 to 1e6 and in scientific notation (``1.2e-12``) outside; a value that rounds to zero
at that precision is ``0``. Lengths and angles (``m``, ``rad``) are scaled to an SI prefix
(``1.337e-05 m`` is ``13.37 µm``).
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

__all__ = ["Formatted", "number", "percent", "plain_exponents", "decade_labels", "DIGITS", "NO_VALUE"]

#: Significant digits unless a caller asks otherwise.
DIGITS = 4

#: The text of a missing value.
NO_VALUE = "—"

# Units that take an SI prefix (the stage's errors are µm and µrad); others are written as given.
_PREFIXED = ("m", "rad")
_PREFIXES = ((1e0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n"), (1e-12, "p"))


class Formatted(str):
    """Text of a number (from :func:`number`): tables align it to the right like a number."""


def _plain(v: float, digits: int) -> str:
    """``v`` with at most ``digits`` significant digits, plain from 1e-3 to 1e6, else scientific."""
    if v == 0:
        return "0"
    exponent = math.floor(math.log10(abs(v)))
    if -3 <= exponent < 6:
        decimals = max(digits - 1 - exponent, 0)
        return _trim(f"{v:.{decimals}f}")
    mantissa, exp = f"{v:.{digits - 1}e}".split("e")
    return f"{_trim(mantissa)}e{int(exp)}"


def _trim(text: str) -> str:
    """Trailing zeros of a decimal fraction say a precision the value does not have: drop them."""
    return text.rstrip("0").rstrip(".") if "." in text else text


def number(value: Any, unit: str = "", digits: int = DIGITS) -> Formatted:
    """``value`` as text with ``digits`` significant digits and its unit.

    Parameters
    ----------
    value : float, int, bool, None or numpy scalar
        None is :data:`NO_VALUE`; bools are ``yes``/``no``; integers are exact; NaN is ``n/a``.
    unit : str
        Appended after a space (``"Hz"``, ``"dB"``, ``"deg"``, ``"%"``); ``m`` and ``rad`` get an SI
        prefix so that the number is between 1 and 1000.
    digits : int
        Significant digits (1..15).

    Examples
    --------
    >>> number(6.664544, "Hz"), number(1.337e-05, "m"), number(-0.0001, "dB", 3), number(0.30000000000000004)
    ('6.665 Hz', '13.37 µm', '-1e-4 dB', '0.3')
    """
    return Formatted(_number(value, unit, digits))


def _number(value: Any, unit: str, digits: int) -> str:
    if value is None:
        return NO_VALUE
    if isinstance(value, (bool, np.bool_)):
        return "yes" if bool(value) else "no"
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    suffix = f" {unit}" if unit else ""
    if isinstance(value, (int, np.integer)):
        return f"{int(value)}{suffix}"
    v = float(value)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return ("∞" if v > 0 else "-∞") + suffix
    digits = int(min(max(digits, 1), 15))
    if unit in _PREFIXED and v != 0:
        for scale, prefix in _PREFIXES:
            if abs(v) >= scale * (1 - 1e-9) or scale == _PREFIXES[-1][0]:
                v, suffix = v / scale, f" {prefix}{unit}"
                break
    # significant digits, not fixed decimals: a small value keeps its digits ("-4e-4 dB"), so no
    # "-0.00" can appear; -0.0 itself compares equal to 0 and is written "0"
    return _plain(float(f"{v:.{digits - 1}e}"), digits) + suffix


def percent(before: float | None, after: float | None, digits: int = 3) -> Formatted:
    """The change ``100 (after - before) / before`` as ``-73.2 %``; :data:`NO_VALUE` when undefined.

    Parameters
    ----------
    before, after : float or None
        The value before and after (same unit); the change is undefined when either is None or
        ``before`` is zero.
    digits : int, optional
        Significant digits of the percentage (as :func:`number`).
    """
    if before is None or after is None or not before:
        return Formatted(NO_VALUE)
    return number(100.0 * (float(after) - float(before)) / float(before), "%", digits)


_PYTHON_EXPONENT = re.compile(r"(\d)e([+-])0*(\d)")


def plain_exponents(text: str | None) -> str | None:
    """Free text from a stage file (an explanation, a regime) with Python's ``2.9e-09`` written
    ``2.9e-9`` and ``1e+06`` written ``1e6``, as :func:`number` writes them.

    Parameters
    ----------
    text : str or None
        The text (any other object is taken as its ``str``); None stays None.
    """
    if text is None:
        return None
    return _PYTHON_EXPONENT.sub(lambda m: f"{m.group(1)}e{'-' if m.group(2) == '-' else ''}{m.group(3)}", str(text))


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def decade_labels(values) -> list[str]:
    """Tick labels of a log axis in plain text: ``0.01`` to ``1000``, or ``10⁻²⁰`` (no mathtext).

    The decades of one axis are written alike: as decimals when every non-zero value lies between
    0.01 and 1000 in magnitude, else all as ``10`` with a superscript exponent. Zero (a symlog
    axis) is ``0``, a negative value carries a minus sign, a value that is not a power of ten is
    written by :func:`number`.

    Parameters
    ----------
    values : sequence of float
        The tick positions of one axis.

    Examples
    --------
    >>> decade_labels([0.1, 1, 10, 100]), decade_labels([1e-20, 1e-19]), decade_labels([-10, 0, 10])
    (['0.1', '1', '10', '100'], ['10⁻²⁰', '10⁻¹⁹'], ['-10', '0', '10'])
    """
    values = [float(v) for v in values]
    plain = all(1e-2 * (1 - 1e-9) <= abs(v) <= 1e3 * (1 + 1e-9) for v in values if v != 0)
    labels = []
    for v in values:
        exponent = round(math.log10(abs(v))) if v != 0 and math.isfinite(v) else None
        if exponent is None or not math.isclose(abs(v), 10.0 ** exponent, rel_tol=1e-9):
            labels.append(str(number(v)))
        elif plain:
            labels.append(("-" if v < 0 else "") + f"{10.0 ** exponent:g}")
        else:
            labels.append(("-" if v < 0 else "") + "10" + str(exponent).translate(_SUPERSCRIPT))
    return labels
