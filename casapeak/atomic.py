"""Atomic file writes: a temporary file in the target folder, flushed, then renamed.

A crash or Ctrl-C in the middle of a write leaves either the old file or no file, never a
half-written one that looks complete (``os.replace`` is atomic on POSIX within one folder).
"""

from __future__ import annotations

import io
import os
import secrets
from pathlib import Path

import numpy as np

from casapeak.exceptions import ResultsError

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_save_npz"]


def _folder_fd(folder: Path) -> int:
    """A descriptor of ``folder`` itself, refused (OSError) where it is a symbolic link (O_NOFOLLOW)
    or not a folder: a link planted as a sub-folder of a results folder is never written through."""
    return os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    The temporary file is made with ``O_CREAT | O_EXCL | O_NOFOLLOW`` and renamed over the target
    relative to a descriptor of the target's folder (``openat``/``renameat``), and that folder is
    opened with ``O_NOFOLLOW``: neither a symbolic link planted at the target (the rename replaces
    the link itself) nor one planted as its folder is followed.

    Parameters
    ----------
    path : str or PathLike
        Target file (its folder is made if missing).
    data : bytes
        Content.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        folder = _folder_fd(target.parent)
    except OSError as err:
        raise ResultsError(f"cannot write {target}: {err.strerror or err} (expected a writable folder that is not a "
                           f"symbolic link)") from err
    tmp_name = f".{target.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"
    try:
        try:
            handle = os.open(tmp_name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                             0o666, dir_fd=folder)  # less the umask, as open() does
            with os.fdopen(handle, "wb") as stream:
                stream.write(data)
                stream.flush()
                os.fsync(stream.fileno())
            # renameat within the folder's descriptor; written as paths through /proc/self/fd (the
            # same directory, found by its descriptor, not by its name) where there is one
            base = f"/proc/self/fd/{folder}" if os.path.isdir(f"/proc/self/fd/{folder}") else str(target.parent)
            os.replace(os.path.join(base, tmp_name), os.path.join(base, target.name))
        except BaseException as err:
            # Remove the partial file whatever happened (KeyboardInterrupt included), then re-raise.
            try:
                os.unlink(tmp_name, dir_fd=folder)
            except OSError:
                pass
            if isinstance(err, OSError):
                raise ResultsError(f"cannot write {target}: {err.strerror or err}") from err
            raise
    finally:
        os.close(folder)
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
