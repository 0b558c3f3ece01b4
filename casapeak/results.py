"""A results folder that survives crashes: stages written atomically, a manifest that tells.

Layout of a run folder::

    manifest.json         status ("running", "complete", "failed", "interrupted"), config hash, stages done, versions
    config.toml           the validated configuration the run used
    <stage>.json          the stage's summary (numbers a person reads)
    <stage>.npz           the stage's arrays

A stage counts as done only when its files are on disk and the manifest records it with
the sha256 of each file, so a crash between the two writes (or a file damaged later) makes
the stage run again instead of being trusted. A re-run of the same configuration in the same
folder resumes from the completed stages; a different configuration is refused unless
``overwrite`` is asked for, so finished results are never replaced by accident.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import stat
import time
import weakref
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from casapeak import config as config_io
from casapeak.config_types import thaw
from casapeak.atomic import atomic_save_npz, atomic_write_text
from casapeak.strict_json import dumps as strict_json_dumps
from casapeak.exceptions import ResultsError, interrupted

__all__ = ["MANIFEST", "LOCK", "FORMAT_VERSION", "STATUSES", "run_identity", "config_sha256", "dumps_json",
           "RunFolder", "STAGE_FOLDERS", "mismatched_files", "read_inside", "read_manifest", "verify_files"]

MANIFEST = "manifest.json"
LOCK = ".lock"
FORMAT_VERSION = 1
STATUSES = ("running", "complete", "failed", "interrupted")


#: Sub-folders a stage writes besides its ``<stage>.json`` / ``.npz``: their files are the stage's
#: files too, listed in the manifest as ``<folder>/<name>`` with their sha256.
STAGE_FOLDERS = {"design": "design_export"}
#: Names the folder may hold before a run without being anyone else's: the lock, atomic writes' temporaries.
_OWN_LEFTOVERS = re.compile(r"\.lock\Z|\..+\.tmp\Z")
_LISTED_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\Z")


def read_inside(folder, relative: str) -> bytes:
    """The bytes of ``folder/relative``, every component below ``folder`` opened relative to the one
    above with ``O_NOFOLLOW`` (``openat``): a symbolic link inside the folder is never followed.

    Parameters
    ----------
    folder : str or Path
        The results folder (itself followed, as the user named it).
    relative : str
        The file below it, ``/``-separated (``"scan.npz"``, ``"design_export/design.json"``).

    Raises
    ------
    OSError
        If a component is a symbolic link (``ELOOP``), missing, or the file is not a plain file.
    """
    parts = relative.split("/")
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for part in parts[:-1]:
            inner = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=fd)
            os.close(fd)
            fd = inner
        leaf = os.open(parts[-1], os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=fd)
    finally:
        os.close(fd)
    with os.fdopen(leaf, "rb") as stream:
        if not stat.S_ISREG(os.fstat(stream.fileno()).st_mode):
            raise OSError(errno.EINVAL, "not a regular file")
        return stream.read()


def _sha256(path: Path, relative: str | None = None) -> str:
    data = path.read_bytes() if relative is None else read_inside(path, relative)
    return hashlib.sha256(data).hexdigest()


def mismatched_files(folder, manifest: dict) -> list[str]:
    """The files the manifest lists whose sha256 differs, or that are missing or are not plain files.

    Parameters
    ----------
    folder : str or Path
        The results folder.
    manifest : dict
        Its manifest (:func:`read_manifest`).

    Returns
    -------
    list of str
        ``"<file>: <what is wrong>"`` for each, in the manifest's order; empty when all match.
    """
    folder = Path(folder)
    listed = [(name, digest) for entry in manifest.get("stages", {}).values() for name, digest in entry["files"].items()]
    listed += list((manifest.get("files") or {}).items())
    out = []
    for name, digest in listed:
        try:
            actual = _sha256(folder, name)
        except OSError as err:
            out.append(f"{name}: cannot be read as a plain file ({err.strerror or err})")
            continue
        if actual != digest:
            out.append(f"{name}: sha256 {actual[:16]}... differs from the manifest's {digest[:16]}...")
    return out


def verify_files(folder, manifest: dict) -> None:
    """Check every file the manifest lists against its sha256 (:func:`mismatched_files`).

    Parameters
    ----------
    folder : str or Path
        The results folder.
    manifest : dict
        Its manifest.

    Raises
    ------
    ResultsError
        Naming each file that differs (exit code 5): the folder was changed after the run wrote it.
    """
    bad = mismatched_files(folder, manifest)
    if bad:
        raise ResultsError(f"{folder}: {len(bad)} file{'s' if len(bad) > 1 else ''} differ from what the run wrote "
                           f"(manifest.json): " + "; ".join(bad) + "; run 'casapeak design' again on the folder "
                           "to recompute the stages concerned")


def run_identity(config: dict) -> dict:
    """What a run's results depend on beyond the config text: the FMU file's content, so a plant
    swapped at the same path is noticed.

    Parameters
    ----------
    config : dict
        A study configuration; its ``plant.fmu`` path is read.

    Returns
    -------
    dict
        ``{"fmu_sha256": hex digest, or None when there is no file at that path}``.
    """
    fmu = Path(str(thaw(config).get("plant", {}).get("fmu", "")))  # a StudyConfig or a stored dict
    try:
        return {"fmu_sha256": _sha256(fmu) if fmu.is_file() else None}
    except OSError:  # a path the system cannot take: no file there (loading it says why)
        return {"fmu_sha256": None}


def config_sha256(config: dict) -> str:
    """The run's identity: the configuration without ``[output]`` (where and how results are
    shown does not change them) and :func:`run_identity`.

    Parameters
    ----------
    config : dict
        The validated study configuration.

    Returns
    -------
    str
        The sha256 (hex) of its TOML text (with ``[output]`` at its defaults) and its identity.
    """
    content = {k: v for k, v in thaw(config).items() if k != "output"}
    text = config_io.dumps({**config_io.default_config(), **content, "output": config_io.default_config()["output"]})
    return hashlib.sha256((text + json.dumps(run_identity(config), sort_keys=True)).encode()).hexdigest()


def dumps_json(data: Any) -> str:
    """Strict JSON of ``data``, indented and with sorted keys, as every results file is written.

    Parameters
    ----------
    data : object
        The document (numpy values, paths and dataclasses allowed; non-finite numbers become
        ``null`` with a note, see :func:`casapeak.strict_json.dumps`).
    """
    return strict_json_dumps(data, indent=2, sort_keys=True)


class RunFolder:
    """The results folder of one design run.

    Parameters
    ----------
    path : path
        Folder to write; created if missing.
    config : dict
        The validated study configuration (``casapeak.config.validate``).
    overwrite : bool
        Start afresh even if the folder holds results of another configuration.
    lock : bool
        Hold an exclusive lock on the folder until :meth:`close` (or this process ends), so that
        a second run on the same folder is refused (ResultsError naming the holder's pid)
        instead of both writing into it.
    """

    def __init__(self, path, config: dict, overwrite: bool = False, lock: bool = False):
        self.path = _results_folder(Path(path))
        self.config = config
        self.config_hash = config_sha256(config)
        self._lock = None
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ResultsError(f"cannot create results folder {self.path}: {err.strerror or err}; "
                               "choose a writable folder (output.folder or --out)") from err
        self.path = self.path.resolve()  # from here on every file is opened below it, links not followed
        if lock:
            self._lock = _acquire_lock(self.path)
            self._release = weakref.finalize(self, _release_lock, self._lock, self.path / LOCK)
        try:
            existing = self._read_manifest()
        except ResultsError:
            if not overwrite:
                self.close()
                raise
            existing = None  # a damaged manifest is replaced when asked to
        if existing is None and not overwrite:
            foreign = _foreign_entries(self.path)
            if foreign == ["config.toml"] and _same_text(self.path / "config.toml", config_io.dumps(config)):
                # a run of this very configuration stopped between its config.toml and its first
                # manifest (a worker killed at the start): its own leftover, taken over
                foreign = []
            if foreign:
                self.close()
                shown = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
                raise ResultsError(f"{self.path} is not empty ({shown}) and is not a casapeak results folder (no "
                                   f"{MANIFEST}); its files would be replaced: choose an empty or new folder, or "
                                   f"--overwrite to write into it anyway")
        if existing is not None and existing.get("config_sha256") != self.config_hash and not overwrite:
            self.close()
            raise ResultsError(f"{self.path} holds results of a different configuration or FMU file "
                               f"(status {existing.get('status')!r}); use another folder or --overwrite")
        if existing is None or overwrite or existing.get("config_sha256") != self.config_hash:
            from casapeak import __version__

            self.manifest = {"format_version": FORMAT_VERSION, "status": "running", "config_sha256": self.config_hash,
                             "identity": run_identity(config), "casapeak_version": __version__,
                             "started_unix": time.time(), "stages": {}}
        else:
            self.manifest = existing
            self.manifest["status"] = "running"
        config_file = atomic_write_text(self.path / "config.toml", config_io.dumps(config))
        self.manifest["files"] = {config_file.name: _sha256(self.path, config_file.name)}
        self._write_manifest()

    def close(self) -> None:
        """Release the folder's lock (if held)."""
        if self._lock is not None:
            self._release()
            self._lock = None

    # --- manifest ------------------------------------------------------------------------------
    def _read_manifest(self) -> dict | None:
        if not (self.path / MANIFEST).exists():
            return None
        return read_manifest(self.path)

    def _write_manifest(self) -> None:
        atomic_write_text(self.path / MANIFEST, dumps_json(self.manifest))

    @property
    def status(self) -> str:
        """The manifest's status: one of :data:`STATUSES`."""
        return self.manifest["status"]

    # --- stages --------------------------------------------------------------------------------
    def has_stage(self, name: str) -> bool:
        """True when the stage was completed and its files are intact.

        Parameters
        ----------
        name : str
            The stage, e.g. ``"plant"``.
        """
        entry = self.manifest["stages"].get(name)
        if not entry:
            return False
        for filename, digest in entry["files"].items():
            try:
                if _sha256(self.path, filename) != digest:
                    return False
            except OSError:  # missing, or a link planted in its place
                return False
        return True

    def save_stage(self, name: str, summary: dict, arrays: dict[str, np.ndarray] | None = None) -> None:
        """Write a completed stage: arrays and summary first, then the manifest that vouches for them.

        Parameters
        ----------
        name : str
            The stage; its files are ``<name>.json`` and ``<name>.npz``, and every file of its
            folder in :data:`STAGE_FOLDERS` (the design stage's ``design_export/``).
        summary : dict
            The stage's summary, written as strict JSON (:func:`dumps_json`).
        arrays : dict of str to ndarray, optional
            The stage's arrays; none given: no ``.npz`` is written.
        """
        files = {}
        if arrays:
            npz = atomic_save_npz(self.path / f"{name}.npz", **{k: np.asarray(v) for k, v in arrays.items()})
            files[npz.name] = _sha256(self.path, npz.name)
        js = atomic_write_text(self.path / f"{name}.json", dumps_json(summary))
        files[js.name] = _sha256(self.path, js.name)
        files.update(self._folder_files(STAGE_FOLDERS.get(name)))
        self.manifest["stages"][name] = {"files": files, "finished_unix": time.time()}
        self._write_manifest()

    def _folder_files(self, sub: str | None) -> dict[str, str]:
        """``{"<sub>/<name>": sha256}`` of every file a stage wrote into its sub-folder ``sub``."""
        if sub is None or not (self.path / sub).is_dir():
            return {}
        out = {}
        with os.scandir(self.path / sub) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                if entry.name.startswith("."):  # an atomic write's temporary file
                    continue
                if not entry.is_file(follow_symlinks=False) or not _LISTED_NAME.match(entry.name):
                    raise ResultsError(f"{self.path / sub / entry.name} is not a plain file of the run (a link, a "
                                       f"folder or an unexpected name); remove it and run again")
                out[f"{sub}/{entry.name}"] = _sha256(self.path, f"{sub}/{entry.name}")
        return out

    def load_stage(self, name: str) -> tuple[dict, dict[str, np.ndarray]]:
        """The summary and arrays of a completed stage.

        Parameters
        ----------
        name : str
            The stage.

        Returns
        -------
        summary : dict
        arrays : dict of str to ndarray
            Empty when the stage wrote no arrays.

        Raises
        ------
        ResultsError
            If the stage is not complete or its files do not match the manifest, or a file
            cannot be read.
        """
        if not self.has_stage(name):
            raise ResultsError(f"stage {name!r} is not complete in {self.path}")
        file = self.path / f"{name}.json"
        try:
            summary = json.loads(read_inside(self.path, file.name).decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise ResultsError(f"{file} is unreadable ({err}); run the stage again (delete the file)") from err
        if not isinstance(summary, dict):
            raise ResultsError(f"{file}: expected a JSON object, got {type(summary).__name__}; run the stage again")
        arrays = {}
        npz = self.path / f"{name}.npz"
        if npz.name in self.manifest["stages"][name]["files"]:
            try:
                with io.BytesIO(read_inside(self.path, npz.name)) as stream, np.load(stream, allow_pickle=False) as z:
                    arrays = {k: z[k] for k in z.files}
            except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
                raise ResultsError(f"{npz} is not a readable array file ({type(err).__name__}: {err}); "
                                   "run the stage again (delete the file)") from err
        return summary, arrays

    def file(self, name: str) -> Path:
        """The path of ``name`` in the folder.

        Parameters
        ----------
        name : str
            A file name (relative to the folder).
        """
        return self.path / name

    def mark_complete(self) -> None:
        """Record the run as complete in the manifest."""
        self.manifest["status"] = "complete"
        self.manifest["finished_unix"] = time.time()
        self._write_manifest()

    def mark_failed(self, error: BaseException) -> None:
        """Record the run as failed, or interrupted when ``error`` is an interrupt, with the error.

        Parameters
        ----------
        error : BaseException
            Why the run ended; its type and message go into the manifest's ``error``.
        """
        self.manifest["status"] = "interrupted" if interrupted(error) else "failed"
        self.manifest["error"] = f"{type(error).__name__}: {error}"
        self._write_manifest()


def _results_folder(path: Path) -> Path:
    """``path``, refused with a clear message where it is a symbolic link to nothing or a path the
    system cannot take (too long, a loop)."""
    try:
        path.lstat()
    except (FileNotFoundError, NotADirectoryError):  # to be made (which says why it cannot be)
        return path
    except OSError as err:
        raise ResultsError(f"results folder {_shown(path)} cannot be used: {err.strerror or err}; choose "
                           f"another folder (output.folder or --out)") from None
    if path.is_symlink() and not path.exists():
        raise ResultsError(f"results folder {path} is a symbolic link to {os.readlink(path)!r}, which does not "
                           f"exist; remove the link or choose another folder (output.folder or --out)")
    return path


def _shown(path) -> str:
    """A path for a message: whole up to 200 characters, else its start and end with its length."""
    text = str(path)
    return text if len(text) <= 200 else f"{text[:100]}...{text[-60:]} ({len(text)} characters)"


def _same_text(path: Path, text: str) -> bool:
    """``path`` is a plain file (not a link) holding exactly ``text``."""
    try:
        return path.is_file() and not path.is_symlink() and path.read_text() == text
    except (OSError, UnicodeDecodeError):
        return False


def _foreign_entries(folder: Path) -> list[str]:
    """What ``folder`` holds besides the leftovers of a casapeak run (its lock, temporary files)."""
    try:
        return sorted(n for n in os.listdir(folder) if not _OWN_LEFTOVERS.match(n))
    except OSError as err:
        raise ResultsError(f"cannot list results folder {folder}: {err.strerror or err}") from err


def _acquire_lock(folder: Path) -> int:
    """An exclusive, non-blocking lock on ``folder/.lock`` holding this pid; ResultsError if held.

    The lock file is opened with ``O_NOFOLLOW`` and refused unless it is a plain file with one
    link: a symbolic or hard link planted as ``.lock`` in a handed-over folder would otherwise make
    the truncation below empty a file elsewhere."""
    import fcntl

    file = folder / LOCK
    while True:
        try:
            fd = os.open(file, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as err:
            why = "it is a symbolic link" if err.errno == errno.ELOOP else (err.strerror or str(err))
            raise ResultsError(f"cannot use the lock file {file}: {why}; remove it if no casapeak run uses "
                               f"the folder") from err
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
            os.close(fd)
            raise ResultsError(f"cannot use the lock file {file}: it is not a plain file of this folder "
                               f"({info.st_nlink} links); remove it if no casapeak run uses the folder")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise ResultsError(f"{folder} is in use by pid {holder} (another casapeak run); wait for it to end "
                               "or choose another folder (output.folder or --out)") from None
        # The holder before us removes the file as it releases it: lock the file that is there now.
        try:
            same = os.stat(file, follow_symlinks=False).st_ino == info.st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _release_lock(fd: int, file: Path) -> None:
    """Remove the lock file (so the folder is as it was) while still holding it, then release."""
    try:
        if os.stat(file, follow_symlinks=False).st_ino == os.fstat(fd).st_ino:
            file.unlink()
    except OSError:
        pass
    os.close(fd)


def _manifest_problems(data) -> list[str]:
    if not isinstance(data, dict):
        return [f"expected a JSON object, got {type(data).__name__}"]
    problems = []
    if data.get("status") not in STATUSES:
        problems.append(f"status: expected one of {list(STATUSES)}, got {data.get('status')!r}")
    if not isinstance(data.get("config_sha256"), str):
        problems.append(f"config_sha256: expected a string, got {data.get('config_sha256')!r}")
    stages = data.get("stages")
    if not isinstance(stages, dict):
        problems.append(f"stages: expected an object, got {type(stages).__name__}")
        return problems
    for name, entry in stages.items():
        files = entry.get("files") if isinstance(entry, dict) else None
        if not (isinstance(files, dict) and all(isinstance(v, str) and _listed(k) for k, v in files.items())):
            problems.append(f"stages.{name}: expected {{\"files\": {{file name: sha256}}}}, got {entry!r:.80}")
    top = data.get("files", {})
    if not (isinstance(top, dict) and all(isinstance(v, str) and _listed(k) for k, v in top.items())):
        problems.append(f"files: expected {{file name: sha256}}, got {top!r:.80}")
    return problems


def _listed(name) -> bool:
    """A file name a manifest may list: a plain name, or ``<stage folder>/<plain name>``."""
    if not isinstance(name, str):
        return False
    folder, _, leaf = name.rpartition("/")
    return bool(_LISTED_NAME.match(leaf)) and (folder == "" or folder in STAGE_FOLDERS.values())


def read_manifest(path) -> dict:
    """The manifest of a run folder, or ResultsError if it is not one (or is malformed).

    Parameters
    ----------
    path : str or Path
        The results folder.

    Raises
    ------
    ResultsError
        If the folder has no manifest, it cannot be read as JSON, or it is not a valid manifest
        (status, config hash or stage entries; every problem listed).
    """
    file = Path(path) / MANIFEST
    try:
        file.stat()
    except FileNotFoundError:
        raise ResultsError(f"{_shown(path)} is not a casapeak results folder (no {MANIFEST})") from None
    except OSError as err:
        raise ResultsError(f"results folder {_shown(path)} cannot be read: {err.strerror or err}") from None
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ResultsError(f"{file} is unreadable ({err}); the folder is not a casapeak run") from err
    problems = _manifest_problems(data)
    if problems:
        raise ResultsError(f"{file} is not a valid casapeak manifest: " + "; ".join(problems)
                           + "; use another folder or --overwrite")
    return data
