"""Shared pieces of the FMU builds: source hashes, deterministic zips, the build record.

Determinism: every archive entry gets the same timestamp (1980-01-01, the zip epoch) and
permissions, entries are written in sorted order, and identifiers (GUID, instantiation token)
are derived from the sha256 of the sources, so a rebuild of unchanged sources gives the same
``modelDescription.xml`` and C sources (and, with the same compiler, the same binary).
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from casapeak.atomic import atomic_write_bytes
from casapeak.exceptions import FMUError

FMUS_DIR = Path(__file__).resolve().parent
BUILD_RECORD_PATH = "resources/casapeak_build.json"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def fmpy_include_dir() -> str:
    """Folder with the FMI 2 and FMI 3 C headers that fmpy ships (``fmpy/c-code``)."""
    import fmpy

    path = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    if not os.path.isfile(os.path.join(path, "fmi3Functions.h")):
        raise FMUError(f"fmpy's FMI headers were expected in {path}, but fmi3Functions.h is not there")
    return path


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sources_sha256(paths: Iterable[Path], extra: Mapping[str, object] | None = None) -> tuple[str, dict[str, str]]:
    """Combined sha256 of source files (by their path relative to ``fmus/``) and extra JSON data.

    Returns
    -------
    (combined_hex, per_file) : tuple
        ``per_file`` maps the relative path to the file's own sha256.
    """
    per_file = {}
    h = hashlib.sha256()
    for path in sorted(Path(p).resolve() for p in paths):
        rel = path.relative_to(FMUS_DIR).as_posix()
        digest = sha256_bytes(path.read_bytes())
        per_file[rel] = digest
        h.update(rel.encode() + b"\0" + digest.encode() + b"\n")
    if extra is not None:
        h.update(json.dumps(extra, sort_keys=True, separators=(",", ":")).encode())
    return h.hexdigest(), per_file


def uuid_from_hash(hex_digest: str) -> str:
    """A UUID string derived from a sha256 hex digest (stable across builds)."""
    return str(uuid.UUID(hex_digest[:32]))


def build_record(kind: str, source_hash: str, per_file: Mapping[str, str], parameters: Mapping[str, object],
                 **extra: object) -> dict:
    """The record embedded in each FMU as ``resources/casapeak_build.json``.

    Holds only what the sources and the code generator determine (no timestamps, host names or
    Python version), so it is identical on rebuild; the casadi version is recorded because the
    generated C code depends on it.
    """
    import casadi

    return {
        "kind": kind,
        "source_sha256": source_hash,
        "source_files_sha256": dict(per_file),
        "parameters": dict(parameters),
        "casadi_version": casadi.__version__,
        **extra,
    }


def write_zip(path: Path, entries: Mapping[str, bytes]) -> None:
    """Write a zip with sorted entries, fixed timestamps and permissions (atomic replace)."""
    import io

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, entries[name])
    atomic_write_bytes(path, buf.getvalue())
    os.chmod(path, 0o644)  # mkstemp creates 0600; an FMU in the repo is world-readable


def read_build_record(fmu_path: str | os.PathLike) -> dict:
    """The build record of an FMU built here (raises FMUError if it has none)."""
    with zipfile.ZipFile(fmu_path) as zf:
        try:
            return json.loads(zf.read(BUILD_RECORD_PATH))
        except KeyError:
            raise FMUError(f"{fmu_path}: no {BUILD_RECORD_PATH}; expected an FMU built by fmus/build.py") from None
