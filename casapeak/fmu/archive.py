"""Check an FMU archive before anything in it is loaded, and extract it safely.

An FMU is a zip archive that carries native code. Everything here looks only at the archive's
directory, sizes and ``modelDescription.xml``; no shared library is opened. The checks, in order:
a regular file; a zip; no unsafe entry names (absolute paths, ``..`` components, drive letters,
backslashes), no symbolic links, no special files; not too many entries; declared unpacked size
under a limit and no zip-bomb compression ratio, of any entry above 4 KiB or of all of them together; no entry twice with different
content (byte-identical copies, as some FMU builds write them, are accepted and extracted once); ``modelDescription.xml`` present
and valid (every problem reported at once, see :mod:`casapeak.fmu.description`); FMI version and
kind supported; a binary for this platform for each kind.

Extraction re-checks sizes while writing (the sizes in a zip directory can lie) and writes only
into a fresh private temporary folder (mode 0700).
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import stat
import sys
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from casapeak.exceptions import ConfigError, FMUArchiveError, ModelDescriptionError
from casapeak.fmu.description import MAX_DESCRIPTION_BYTES, ModelDescription, parse_model_description

#: Default limit on the sum of uncompressed entry sizes (bytes).
DEFAULT_MAX_UNPACKED_BYTES = 1 << 30
#: An entry larger than MIN_BOMB_BYTES whose size/compressed-size ratio exceeds this is refused,
#: and so is an archive whose entries together exceed it (many small entries add up: 1000 of
#: 1 MiB at ratio 1000 unpack to 1 GB from 1 MB). FMUs compress 3-10x (binaries, XML).
MAX_COMPRESSION_RATIO = 200.0
#: Below this an entry's ratio says nothing (a few bytes of zip header per entry); the total counts it.
MIN_BOMB_BYTES = 4096
#: The archive's total ratio is checked once its entries unpack to more than this, in bytes.
MIN_TOTAL_BOMB_BYTES = 1 << 20
#: Most entries an FMU may have.
MAX_ENTRIES = 20000

_CHUNK_BYTES = 1 << 20


def platform_folders() -> dict[str, str]:
    """Binary folder names of this platform, per FMI version (e.g. linux64 / x86_64-linux)."""
    import platform as _platform

    machine = _platform.machine().lower()
    arch = {"amd64": "x86_64", "x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}.get(machine, machine)
    if sys.platform.startswith("linux"):
        system, fmi2 = "linux", "linux"
    elif sys.platform == "darwin":
        system, fmi2 = "darwin", "darwin"
    elif sys.platform.startswith("win"):
        system, fmi2 = "windows", "win"
    else:
        system, fmi2 = sys.platform, sys.platform
    bits = "64" if sys.maxsize > 2**32 else "32"
    return {"2.0": f"{fmi2}{bits}", "3.0": f"{arch}-{system}"}


def shared_library_suffix() -> str:
    if sys.platform == "darwin":
        return ".dylib"
    if sys.platform.startswith("win"):
        return ".dll"
    return ".so"


@dataclass(frozen=True)
class ArchiveInfo:
    """What :func:`check_archive` found in an FMU archive.

    Attributes
    ----------
    path : pathlib.Path
        Absolute path of the archive.
    sha256 : str
        Hex SHA-256 of the archive file.
    fmi_version : str
        ``'2.0'`` or ``'3.0'``.
    kinds : frozenset of str
        Supported kinds the FMU declares (``'ModelExchange'``, ``'CoSimulation'``).
    model_identifiers : dict
        kind -> modelIdentifier (the shared library's base name).
    platforms : tuple of str
        Binary platform folders present in the archive (e.g. ``('linux64', 'win64')``).
    binaries : dict
        kind -> archive path of the binary for this platform.
    n_entries : int
    unpacked_bytes : int
        Sum of the declared uncompressed sizes, in bytes.
    description : ModelDescription
    """

    path: Path
    sha256: str
    fmi_version: str
    kinds: frozenset
    model_identifiers: dict
    platforms: tuple
    binaries: dict
    n_entries: int
    unpacked_bytes: int
    description: ModelDescription


def file_sha256(path: os.PathLike | str) -> str:
    """The sha256 of a file's bytes, read in blocks.

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    str
        The digest, 64 hex characters.

    Raises
    ------
    OSError
        If the file cannot be read.
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK_BYTES), b""):
            h.update(block)
    return h.hexdigest()


def _normalise_entry(name: str) -> str:
    """Archive name without a leading './' (CasADi writes './modelDescription.xml')."""
    while name.startswith("./"):
        name = name[2:]
    return name


def _unsafe_reason(name: str) -> str | None:
    if "\x00" in name:
        return "contains a NUL character"
    if "\\" in name:
        return "contains a backslash (a Windows path separator)"
    if name.startswith("/"):
        return "is an absolute path"
    if len(name) >= 2 and name[1] == ":" and name[0].isalpha():
        return "starts with a drive letter"
    if ".." in PurePosixPath(name).parts:
        return "contains a '..' component (path traversal)"
    return None


def _same_content(zf: zipfile.ZipFile, a: zipfile.ZipInfo, b: zipfile.ZipInfo) -> bool:
    """True where two entries hold the same bytes (compared block by block, sizes first)."""
    if a.file_size != b.file_size or a.CRC != b.CRC:
        return False
    with zf.open(a) as fa, zf.open(b) as fb:
        while True:
            block_a, block_b = fa.read(_CHUNK_BYTES), fb.read(_CHUNK_BYTES)
            if block_a != block_b:
                return False
            if not block_a:
                return True


#: Errors a damaged entry raises while it is read (bad CRC, truncated or corrupt data).
_DAMAGED_ENTRY_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, OSError)


def _check_crcs(zf: zipfile.ZipFile, path: Path) -> None:
    """Read every entry to its end, so that zipfile checks its CRC-32; FMUArchiveError on damage."""
    for info in zf.infolist():
        if info.is_dir():
            continue
        try:
            with zf.open(info) as f:
                while f.read(_CHUNK_BYTES):
                    pass
        except _DAMAGED_ENTRY_ERRORS as exc:
            raise FMUArchiveError(f"FMU {str(path)!r} is a damaged zip archive: entry {info.filename!r} cannot be "
                                  f"read back ({exc}); get an intact copy of the file") from None


def _read_description(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path) -> bytes:
    """modelDescription.xml, read in blocks and stopped as soon as it passes its size limit."""
    limit = MAX_DESCRIPTION_BYTES
    refused = ModelDescriptionError(f"{path}: modelDescription.xml is refused", [
        f"it is larger than the limit of {limit} bytes ({limit / 2**20:.0f} MiB); it was not read beyond that"])
    if info.file_size > limit:
        raise refused
    blocks, size = [], 0
    try:
        with zf.open(info) as f:
            while block := f.read(min(_CHUNK_BYTES, limit + 1 - size)):
                blocks.append(block)
                size += len(block)
                if size > limit:
                    raise refused
    except _DAMAGED_ENTRY_ERRORS as exc:
        raise FMUArchiveError(f"FMU {str(path)!r} is a damaged zip archive: modelDescription.xml cannot be "
                              f"read back ({exc})") from None
    return b"".join(blocks)


def check_archive(path, max_unpacked_bytes: int = DEFAULT_MAX_UNPACKED_BYTES) -> ArchiveInfo:
    """Run every archive check on an FMU without loading any of its code.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.fmu`` file.
    max_unpacked_bytes : int
        Limit on the sum of the uncompressed sizes of all entries, in bytes (zip-bomb guard).

    Returns
    -------
    ArchiveInfo

    Raises
    ------
    FMUArchiveError
        Not a file, not a zip, unsafe entries (absolute, ``..``, links, special files), too many
        entries, too large or a suspicious compression ratio, no ``modelDescription.xml``, no
        binary for this platform (the message lists the platforms the archive has).
    ModelDescriptionError
        ``modelDescription.xml`` is malformed, invalid, or declares an unsupported FMI version
        or kind; ``.problems`` lists every problem.
    """
    p = _zip_file(path)
    try:
        zf = zipfile.ZipFile(p)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise FMUArchiveError(f"FMU {str(p)!r} is a damaged zip archive: {exc}") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_ENTRIES:
            raise FMUArchiveError(f"FMU {str(p)!r} has {len(infos)} entries; at most {MAX_ENTRIES} are accepted")
        names, total = _safe_entries(zf, infos, p, max_unpacked_bytes)
        md_info = names.get("modelDescription.xml")
        if md_info is None:
            near = [n for n in names if n.lower().endswith("modeldescription.xml")]
            hint = f" (found {near} instead: it must be at the root)" if near else ""
            raise FMUArchiveError(f"FMU {str(p)!r} has no modelDescription.xml at the archive root{hint}; "
                                  f"every FMU needs one")
        _check_crcs(zf, p)
        xml_bytes = _read_description(zf, md_info, p)
        description = parse_model_description(xml_bytes, source=f"{p}: modelDescription.xml")
        platforms, binaries = _binaries_for_this_platform(names, description, p)
        kinds = frozenset(binaries)
    return ArchiveInfo(
        path=p, sha256=file_sha256(p), fmi_version=description.fmi_version, kinds=kinds,
        model_identifiers={k: description.model_identifiers[k] for k in kinds},
        platforms=tuple(platforms), binaries=binaries, n_entries=len(infos), unpacked_bytes=total,
        description=description,
    )


# --- the steps of check_archive ----------------------------------------------------------------
def _zip_file(path) -> Path:
    """``path`` resolved, when it is a regular file that is a zip archive; FMUArchiveError saying
    what it is otherwise."""
    p = Path(path)
    try:
        p.stat()
    except FileNotFoundError:
        pass  # said below
    except OSError as err:  # a path the system cannot take (too long, a loop, no permission): bad usage
        shown = str(p) if len(str(p)) <= 200 else f"{str(p)[:100]}...{str(p)[-60:]} ({len(str(p))} characters)"
        raise ConfigError(f"FMU path {shown!r} cannot be used", [
            f"{err.strerror or err} ({errno.errorcode.get(err.errno, err.errno)}); expected the path of a "
            f"readable .fmu file"]) from None
    if not p.exists():
        raise FMUArchiveError(f"FMU {str(p)!r} does not exist; expected the path of a .fmu file")
    if not p.is_file():
        raise FMUArchiveError(f"FMU {str(p)!r} is not a regular file (it is a "
                              f"{'directory' if p.is_dir() else 'special file'}); expected a .fmu zip archive")
    p = p.resolve()
    if not zipfile.is_zipfile(p):
        with open(p, "rb") as f:
            magic = f.read(4)
        raise FMUArchiveError(f"FMU {str(p)!r} is not a zip archive (starts with {magic!r}, a zip starts "
                              f"with b'PK\\x03\\x04'); an FMU is a zip file with modelDescription.xml at its root")
    return p


def _entry_refusal(info: zipfile.ZipInfo) -> str | None:
    """Why one entry may not be extracted (absolute, ``..``, a link, a special file, encrypted), or None."""
    reason = _unsafe_reason(info.filename)
    mode = info.external_attr >> 16
    # unix attributes, where present (many writers leave the file-type bits at 0)
    if reason is None and info.create_system == 3 and stat.S_IFMT(mode):
        if stat.S_ISLNK(mode):
            reason = "is a symbolic link"
        elif not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
            reason = "is a special file (device, fifo or socket)"
    if reason is None and info.flag_bits & 0x1:
        reason = "is encrypted"
    return reason


def _safe_entries(zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo], p: Path,
                  max_unpacked_bytes: int) -> tuple[dict[str, zipfile.ZipInfo], int]:
    """The entries by normalised name and their unpacked size in bytes; FMUArchiveError listing every
    unsafe entry, else every differing duplicate, else the size or compression-ratio excess."""
    unsafe, bombs, duplicates = [], [], []
    names: dict[str, zipfile.ZipInfo] = {}
    total = compressed = 0
    for info in infos:
        reason = _entry_refusal(info)
        if reason is not None:
            unsafe.append(f"{info.filename!r} {reason}")
            continue
        total += info.file_size
        compressed += info.compress_size
        if info.file_size > MIN_BOMB_BYTES:
            ratio = info.file_size / max(info.compress_size, 1)
            if ratio > MAX_COMPRESSION_RATIO:
                bombs.append(f"{info.filename!r} expands {ratio:.0f}x "
                             f"({info.compress_size} -> {info.file_size} bytes)")
        normalised = _normalise_entry(info.filename)
        if normalised in names and not info.is_dir():
            first = names[normalised]
            if not _same_content(zf, first, info):
                duplicates.append(f"{info.filename!r} appears twice with different content "
                                  f"({first.file_size} and {info.file_size} bytes, CRC {first.CRC:08x} and "
                                  f"{info.CRC:08x}): which copy an unzip tool keeps is not defined")
            continue  # byte-identical copies (some FMU builds write them) extract to the same file
        names[normalised] = info
    if unsafe:
        raise FMUArchiveError(f"FMU {str(p)!r} has unsafe entries that could write outside the "
                              f"extraction folder; refused:\n" + "\n".join(f"  - {u}" for u in unsafe))
    if duplicates:
        raise FMUArchiveError(f"FMU {str(p)!r} has duplicate entries that differ; refused:\n"
                              + "\n".join(f"  - {d}" for d in duplicates))
    if total > max_unpacked_bytes:
        raise FMUArchiveError(f"FMU {str(p)!r} unpacks to {total} bytes, more than the limit of "
                              f"{max_unpacked_bytes} bytes (max_unpacked_bytes); refused as a possible zip bomb")
    if total > MIN_TOTAL_BOMB_BYTES and total / max(compressed, 1) > MAX_COMPRESSION_RATIO:
        bombs.append(f"all {len(infos)} entries together expand {total / max(compressed, 1):.0f}x "
                     f"({compressed} -> {total} bytes)")
    if bombs:
        raise FMUArchiveError(f"FMU {str(p)!r} has entries with a compression ratio above "
                              f"{MAX_COMPRESSION_RATIO:.0f} (zip bomb); refused:\n" + "\n".join(f"  - {b}" for b in bombs))
    return names, total


def _binaries_for_this_platform(names: dict, description, p: Path) -> tuple[list[str], dict[str, str]]:
    """The platforms the archive has binaries for, and the entry of each interface's binary for this
    platform; FMUArchiveError when there is none (naming what was expected and what is there)."""
    platforms = sorted({n.split("/")[1] for n in names
                        if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[1]})
    folder = platform_folders()[description.fmi_version]
    suffix = shared_library_suffix()
    binaries, missing = {}, []
    for kind, ident in description.model_identifiers.items():
        entry = f"binaries/{folder}/{ident}{suffix}"
        if entry in names:
            binaries[kind] = entry
        else:
            missing.append(f"{kind}: {entry}")
    if not binaries:
        have = ", ".join(platforms) if platforms else "none (no binaries/ folder: a source-only FMU)"
        raise FMUArchiveError(
            f"FMU {str(p)!r} has no binary for this platform ({folder}): expected "
            f"{'; '.join(missing)}. Platforms in the archive: {have}")
    return platforms, binaries


def extract_archive(info: ArchiveInfo, destination: os.PathLike | str | None = None,
                    max_unpacked_bytes: int = DEFAULT_MAX_UNPACKED_BYTES) -> Path:
    """Extract a checked archive into a new private folder, re-checking sizes while writing.

    Parameters
    ----------
    info : ArchiveInfo
        Result of :func:`check_archive` for the same file.
    destination : path, optional
        Parent folder of the new extraction folder (default: the system temp folder).
    max_unpacked_bytes : int
        Limit on the bytes actually written, in bytes.

    Returns
    -------
    pathlib.Path
        The extraction folder (mode 0700); the caller removes it.
    """
    if file_sha256(info.path) != info.sha256:
        raise FMUArchiveError(f"FMU {str(info.path)!r} changed after it was checked "
                              f"(SHA-256 differs); check it again")
    root = Path(tempfile.mkdtemp(prefix="casapeak_fmu_", dir=destination))
    os.chmod(root, 0o700)
    try:
        written = 0
        extracted: set[str] = set()
        with zipfile.ZipFile(info.path) as zf:
            for entry in zf.infolist():
                name = _normalise_entry(entry.filename)
                if _unsafe_reason(entry.filename) is not None:  # checked already; defence in depth
                    raise FMUArchiveError(f"FMU {str(info.path)!r}: unsafe entry {entry.filename!r}")
                target = (root / name).resolve()
                if root.resolve() not in target.parents and target != root.resolve():
                    raise FMUArchiveError(f"FMU {str(info.path)!r}: entry {entry.filename!r} resolves outside "
                                          f"the extraction folder")
                if entry.is_dir() or name == "" or name.endswith("/"):
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                if name in extracted:  # a byte-identical duplicate (check_archive refuses others)
                    continue
                extracted.add(name)
                target.parent.mkdir(parents=True, exist_ok=True)
                entry_written = 0
                with zf.open(entry) as src, open(target, "xb") as dst:
                    while True:
                        block = src.read(_CHUNK_BYTES)
                        if not block:
                            break
                        entry_written += len(block)
                        written += len(block)
                        if entry_written > entry.file_size or written > max_unpacked_bytes:
                            raise FMUArchiveError(
                                f"FMU {str(info.path)!r}: entry {entry.filename!r} unpacks to more than its "
                                f"declared {entry.file_size} bytes or past the limit of {max_unpacked_bytes} "
                                f"bytes; refused as a zip bomb")
                        dst.write(block)
                os.chmod(target, 0o700 if name.startswith("binaries/") else 0o600)
    except _DAMAGED_ENTRY_ERRORS as exc:  # an entry that is both a file and a folder, a bad CRC, ...
        shutil.rmtree(root, ignore_errors=True)
        raise FMUArchiveError(f"FMU {str(info.path)!r} could not be extracted: {exc}") from None
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    return root


__all__ = ["ArchiveInfo", "check_archive", "extract_archive", "file_sha256", "DEFAULT_MAX_UNPACKED_BYTES",
           "MAX_COMPRESSION_RATIO", "MIN_BOMB_BYTES", "MIN_TOTAL_BOMB_BYTES", "ModelDescriptionError"]
