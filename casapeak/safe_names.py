"""Names from an FMU (variables, axes, the model) made safe to use as file names and to show.

An FMU's variable names are the FMU author's text: ``x/../../elsewhere/T`` or a name with a
right-to-left override (U+202E) is a valid FMI name. Such a name never becomes a path, and never
reaches a page or a terminal raw:

* :func:`file_stem` turns a name into a file name of ASCII letters, digits, ``.``, ``_`` and
  ``-`` (no ``/``, no leading dot, at most :data:`MAX_STEM_CHARS` characters). The collision
  rule: a name that is already such a stem is kept as it is; any other name gets ``-`` and the
  first 8 hex digits of the SHA-256 of its UTF-8 bytes appended, so ``x/y`` and ``x_y`` (and
  ``x y``) give different files, and the same name always the same file.
* :func:`inside` resolves a path (symbolic links followed) and checks that it lies inside a folder,
  the last check before the main process writes a file built from a name.
* :func:`visible_text` replaces every control, format (bidirectional overrides and isolates
  included), surrogate, private-use, unassigned and line/paragraph separator character by its
  ``\\uXXXX`` spelling, for HTML and Markdown.
"""

from __future__ import annotations

import hashlib
import os
import re
import unicodedata
from pathlib import Path

from casapeak.exceptions import ResultsError

__all__ = ["MAX_STEM_CHARS", "file_stem", "inside", "visible_text"]

#: The longest stem :func:`file_stem` returns (with its hash suffix), in characters; far below
#: the 255 bytes a file name may have, with room for ``kind_`` prefixes and ``.png``.
MAX_STEM_CHARS = 96
_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\Z")
_UNSAFE_CHARS = re.compile(r"[^A-Za-z0-9._-]+")
_HIDDEN = ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp")


def file_stem(name: str) -> str:
    """A file name (without extension) for ``name``, safe on every file system.

    Parameters
    ----------
    name : str
        A name from an FMU or a configuration (a variable, an axis, a figure's name).

    Returns
    -------
    str
        ``name`` itself where it is ASCII letters, digits, ``.``, ``_``, ``-`` only, starts with a
        letter or digit, has no ``..`` and at most :data:`MAX_STEM_CHARS` characters; else the
        name with every run of other characters replaced by ``_``, cut to length, and
        ``-<first 8 hex digits of its SHA-256>`` appended.
    """
    text = str(name)
    if _SAFE.match(text) and ".." not in text and len(text) <= MAX_STEM_CHARS:
        return text
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    body = _UNSAFE_CHARS.sub("_", text).replace("..", "_").lstrip("._-")[:MAX_STEM_CHARS - 9]
    return f"{body or 'name'}-{digest}"


def inside(folder: os.PathLike | str, path: os.PathLike | str) -> Path:
    """``path`` resolved, after checking that it lies inside ``folder`` (also resolved).

    Parameters
    ----------
    folder : path-like
        The folder every written file must stay in (a results folder).
    path : path-like
        The file about to be written.

    Returns
    -------
    pathlib.Path
        The resolved path.

    Raises
    ------
    ResultsError
        If the resolved path is the folder itself or outside it (a ``..`` or a symbolic link).
    """
    root = Path(folder).resolve()
    target = Path(path).resolve()
    if root not in target.parents:
        raise ResultsError(f"refusing to write {str(path)!r}: it resolves to {str(target)!r}, outside the results "
                           f"folder {str(root)!r}")
    return target


def visible_text(text: str) -> str:
    """``text`` with every invisible or direction-changing character spelled out as ``\\uXXXX``
    (newlines and tabs kept).

    Parameters
    ----------
    text : str
        Text to show in a page (any object is shown as its ``str``).

    Returns
    -------
    str
        The text, each character of category Cc, Cf, Cs, Co, Cn, Zl or Zp (other than newline and
        tab) replaced by its ``unicode_escape`` form, e.g. U+202E by ``\\u202e``.
    """
    out = []
    for ch in str(text):
        if ch in "\n\t" or unicodedata.category(ch) not in _HIDDEN:
            out.append(ch)
        else:
            out.append(ch.encode("unicode_escape", "backslashreplace").decode("ascii"))
    return "".join(out)
