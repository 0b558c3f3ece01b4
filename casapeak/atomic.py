"""Atomic file writes: a temporary file in the target folder, flushed, then renamed.

A crash or Ctrl-C in the middle of a write leaves either the old file or no file, never a
half-written one that looks complete (``os.replace`` is atomic on POSIX within one folder).
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np

from casapeak.exceptions import ResultsError

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_save_npz"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    Parameters
    ----------
    path : str or PathLike
        Target file (its folder must exist).
    data : bytes
        Content.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        raise ResultsError(f"cannot write {target}: {err.strerror or err}; expected a writable folder") from err
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        # mkstemp creates 0600; give the file the mode a plain open() would (0666 less the umask).
        os.chmod(tmp_name, 0o666 & ~_umask())
        os.replace(tmp_name, target)
    except BaseException as err:
        # Remove the partial file whatever happened (KeyboardInterrupt included), then re-raise.
        Path(tmp_name).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise ResultsError(f"cannot write {target}: {err.strerror or err}") from err
        raise
    return target


# Each writer documents its own parameters (numpydoc); the text writer is the bytes writer's.
def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically.

    Parameters
    ----------
    path : str or PathLike
        Target file (its folder must exist).
    text : str
        Content, written as UTF-8.
    """
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """Save arrays as an uncompressed ``.npz`` atomically (``np.load`` reads it back).

    Parameters
    ----------
    path : str or PathLike
        Target ``.npz`` file.
    **arrays : ndarray
        The arrays, by name.
    """
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return atomic_write_bytes(path, buffer.getvalue())
