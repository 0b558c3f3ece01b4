"""Parameter texts written once and named in several numpydoc docstrings.

Functions that take the same arguments (a plant, its controllers, the loop delay; an axes and a
summary) would otherwise repeat the same ``Parameters`` entries word for word, and the copies
drift apart when one is corrected. A module writes each shared entry once, flush left, as a
module constant, and its functions name it on a line of their own::

    _AXES = '''\\
    ax : matplotlib.axes.Axes
        The axes to draw on.'''

    @shared_parameters(ax=_AXES)
    def plot_thing(ax):
        '''Draw the thing.

        Parameters
        ----------
        {{ax}}
        '''

The decorator puts the text in place when the module is imported, indented as the ``{{ax}}``
line was, so ``__doc__`` (what ``help``, Sphinx and the docstring-parameter test read) is the
whole docstring. A block named in the call but not in the docstring, or a ``{{token}}`` left
without a block, is an error at import, so a misspelt name cannot pass silently.
"""

from __future__ import annotations

import re
import sys
import textwrap
from collections.abc import Callable
from typing import TypeVar

from casapeak.exceptions import DocstringError

__all__ = ["shared_parameters", "TOKEN"]

#: A token: ``{{name}}`` with ``name`` a Python identifier (the keyword it is given by).
TOKEN = re.compile(r"\{\{\s*([A-Za-z_][A-Za-z0-9_]*)\s*\}\}")

_Documented = TypeVar("_Documented")


def _block_lines(name: str, text) -> tuple[list[str], list[str]]:
    """The block's lines, flush left and without blank lines around it, and its problems."""
    if not isinstance(text, str):
        return [], [f"block {name!r} must be a str; got {type(text).__name__}"]
    lines = textwrap.dedent(text).strip("\n").splitlines()
    if not any(line.strip() for line in lines):
        return [], [f"block {name!r} is empty; expected the text of one or more numpydoc entries"]
    inner = [m.group(1) for line in lines for m in TOKEN.finditer(line)]
    if inner:
        return [], [f"block {name!r} holds the token(s) {inner}; blocks are substituted once, not nested"]
    return lines, []


def _substitute(doc: str, blocks: dict[str, str]) -> tuple[str, list[str]]:
    """``doc`` with every token line replaced by its block, and the problems found (all of them)."""
    problems: list[str] = []
    lines: dict[str, list[str]] = {}
    for name, text in blocks.items():
        lines[name], found = _block_lines(name, text)
        problems += found
    used: set[str] = set()
    out: list[str] = []
    for number, line in enumerate(doc.splitlines(), start=1):
        tokens = TOKEN.findall(line)
        if not tokens:
            out.append(line)
            continue
        name = tokens[0]
        indent = line[:len(line) - len(line.lstrip())]
        if len(tokens) > 1 or TOKEN.fullmatch(line.strip()) is None:
            problems.append(f"docstring line {number} {line.strip()!r}: a token must stand alone on its line")
        elif name not in blocks:
            problems.append(f"docstring line {number} names {{{{{name}}}}}, but no block {name!r} is given "
                            f"(given: {sorted(blocks) or 'none'})")
        else:
            used.add(name)
            out.extend(indent + block_line if block_line.strip() else "" for block_line in lines[name])
            continue
        out.append(line)
    for name in blocks:
        if name not in used:
            problems.append(f"block {name!r} is given but the docstring has no line {{{{{name}}}}}")
    return "\n".join(out) + ("\n" if doc.endswith("\n") else ""), problems


def shared_parameters(**blocks: str) -> Callable[[_Documented], _Documented]:
    """Decorator: replace each line ``{{name}}`` in the docstring by the block given as ``name``.

    Each block is re-indented to its token line's indentation (the block's own relative
    indentation kept), so the result reads as if written in place. The decorated function or
    class is returned itself, with its ``__doc__`` replaced.

    Parameters
    ----------
    **blocks : str
        The blocks by token name: numpydoc entries (``name : type`` lines with their indented
        descriptions), written flush left; leading and trailing blank lines are dropped.

    Returns
    -------
    callable
        The decorator; it returns the object it is given.

    Raises
    ------
    DocstringError
        When decorating, with every problem listed: no docstring, a block that is not text or is
        empty, a block given whose token the docstring lacks, a token with no block, or a token
        not alone on its line. Under ``python -OO`` (docstrings stripped) nothing is checked.
    """

    def decorate(obj: _Documented) -> _Documented:
        where = f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"
        doc = obj.__doc__
        if doc is None:
            if sys.flags.optimize >= 2:   # -OO stripped every docstring: nothing to fill in
                return obj
            raise DocstringError(f"the docstring of {where} cannot take shared parameters",
                                 [f"it has no docstring; expected one naming {sorted(blocks)} as {{{{name}}}} lines"])
        text, problems = _substitute(doc, blocks)
        if problems:
            raise DocstringError(f"the docstring of {where} cannot take shared parameters", problems)
        obj.__doc__ = text
        return obj

    return decorate
