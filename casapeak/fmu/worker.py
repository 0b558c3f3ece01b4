"""Run an FMU in a separate, contained worker process, with a time limit and a memory limit.

An FMU is untrusted native code: a segfault, an abort, a hang, a runaway allocation or an
attack from inside it must end a worker, never the caller. :class:`WorkerSession` starts

* an isolated interpreter (``python -I -B``: no ``PYTHON*`` variables, no user site, the working
  folder not on ``sys.path``, no bytecode written) with a minimal environment whose ``TMPDIR`` and
  ``HOME`` are the worker's own folder;
* in its own session and process group, so that on a time-out, a crash, a protocol error or
  close the whole group (the worker and anything the FMU forked) is killed and reaped, and with
  ``PR_SET_PDEATHSIG`` so it dies with the caller;
* with its output on a pipe the caller drains into a capped buffer (first and last
  ``log_limit_bytes / 2``, with a note of what was dropped), so a flood fills no disk;
* and the limits of :mod:`casapeak.fmu.sandbox` applied before the FMU's library is loaded.

Replies travel in the data-only frames of :mod:`casapeak.fmu.wire`: the caller never unpickles
what the worker sends, and every read has a deadline; the caller also watches the worker's
pidfd, so a worker that dies while a forked child holds the connection is reported as the crash
it is. When the worker dies, ``os.wait4`` gives its exit status and peak resident memory, from
which the error names what happened: the signal (SIGSEGV, SIGABRT, ...), the exit code, the time
limit, the memory limit or the broken protocol.

The worker is started once per :class:`~casapeak.fmu.model.FMUModel` (that start-up is the main
cost of isolation: see ``benchmarks/bench_linearise.py``) and restarted after a crash.
"""

from __future__ import annotations

import contextlib

import dataclasses
import json
import os
import pickle
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from casapeak import exceptions as _exc
from casapeak.cache import cache_dir
from casapeak.docstrings import shared_parameters
from casapeak.exceptions import FMUCrashError, FMUProtocolError, FMUTimeoutError
from casapeak.fmu import wire
from casapeak.safe_names import visible_text

__all__ = ["DEFAULT_LOG_LIMIT_BYTES", "DEFAULT_MEMORY_LIMIT_BYTES", "OUTPUT_EXCERPT_CHARS", "showing_fmu_output",
           "WorkerSession", "main"]

#: Default address-space limit of a worker, in bytes.
DEFAULT_MEMORY_LIMIT_BYTES = 2 << 30
#: Default cap of the worker output kept by the caller, in bytes.
DEFAULT_LOG_LIMIT_BYTES = 1 << 20
_OPEN_FILES = 256
_STDERR_TAIL_BYTES = 2000
#: Largest excerpt of the worker's output an error carries with ``show_output``, in characters.
OUTPUT_EXCERPT_CHARS = 400
#: Set to "1" (``casapeak --show-fmu-output``): errors of workers carry an excerpt of their output.
_SHOWING_OUTPUT = {"on": False}


@contextlib.contextmanager
def showing_fmu_output(on: bool = True):
    """Within the block, errors of every FMU worker started carry an escaped excerpt of what the
    FMU printed (``casapeak --show-fmu-output``); outside it, only how many bytes it printed.

    Parameters
    ----------
    on : bool
        Show the excerpt.
    """
    before = _SHOWING_OUTPUT["on"]
    _SHOWING_OUTPUT["on"] = bool(on)
    try:
        yield
    finally:
        _SHOWING_OUTPUT["on"] = before
_EXIT_GRACE_S = 2.0
_START_LIMIT_S = 60.0
#: Environment variables a worker keeps from the caller (everything else is dropped).
_KEPT_ENVIRONMENT = ("PATH", "LANG", "LC_ALL", "LD_LIBRARY_PATH", "SYSTEMROOT")
_WARNING_CATEGORIES = {c.__name__: c for c in (UserWarning, RuntimeWarning, DeprecationWarning, FutureWarning)}


def _describe_exit(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = f"signal {sig}"
        return f"was killed by {name} (signal {sig})"
    if os.WIFEXITED(status):
        return f"exited with code {os.WEXITSTATUS(status)}"
    return f"ended with wait status {status}"


def _decode_exception(body, label: str):
    if not (isinstance(body, dict) and isinstance(body.get("name"), str) and isinstance(body.get("message"), str)
            and isinstance(body.get("problems"), list) and all(isinstance(p, str) for p in body["problems"])):
        raise wire.ProtocolError("an error message without name, message and problems")
    name, text, problems = body["name"], body["message"], body["problems"]
    cls = getattr(_exc, name, None)
    if isinstance(cls, type) and issubclass(cls, _exc.CasapeakError):
        if issubclass(cls, _exc.ProblemListMixin):
            return cls(text.split("\n", 1)[0], problems)
        return cls(text)
    # anything else is a bug or an unexpected failure in the worker: say where it came from
    return _exc.FMUError(f"FMU {label!r}: the worker raised {name[:80]}: {text}")


def _checked_protections(hello) -> list[dict]:
    """The protections listed in the worker's greeting, each ``{name, active, detail}``."""
    items = hello.get("protections") if isinstance(hello, dict) else None
    if not isinstance(items, list):
        raise wire.ProtocolError("the greeting lists no protections")
    out = []
    for item in items:
        if not (isinstance(item, dict) and set(item) == {"name", "active", "detail"} and isinstance(item["name"], str)
                and isinstance(item["active"], bool) and isinstance(item["detail"], str)):
            raise wire.ProtocolError("a protection is not {name, active, detail}")
        out.append(dict(item))
    return out


def _checked_progress(update) -> dict:
    """A progress update from the worker, checked: {id, desc, done, total, closed}."""
    if not (isinstance(update, dict) and set(update) == {"id", "desc", "done", "total", "closed"}
            and isinstance(update["id"], int) and isinstance(update["desc"], str)
            and isinstance(update["done"], (int, float)) and isinstance(update["closed"], bool)
            and (update["total"] is None or isinstance(update["total"], (int, float)))):
        raise wire.ProtocolError("a progress message is not {id, desc, done, total, closed}")
    desc = "".join(ch for ch in update["desc"][:80] if ch.isprintable())
    return dict(update, desc=desc)


class _OutputTail:
    """Drain a pipe in a thread, keeping its first and last ``limit / 2`` bytes."""

    def __init__(self, fd: int, limit: int):
        self._fd = fd
        self._half = max(1, limit // 2)
        self._head = bytearray()
        self._tail = bytearray()
        self.total = 0
        self._thread = threading.Thread(target=self._drain, name="casapeak-worker-output", daemon=True)
        self._thread.start()

    def _drain(self):
        while True:
            try:
                chunk = os.read(self._fd, 1 << 16)
            except OSError:
                break
            if not chunk:
                break
            self.total += len(chunk)
            room = self._half - len(self._head)
            if room > 0:
                self._head += chunk[:room]
                chunk = chunk[room:]
            if chunk:
                self._tail += chunk
                if len(self._tail) > 2 * self._half:
                    del self._tail[:-self._half]

    @property
    def kept_bytes(self) -> int:
        """Bytes held in memory (at most 1.5 x the limit, however much the worker printed)."""
        return len(self._head) + len(self._tail)

    def text(self) -> str:
        tail = bytes(self._tail[-self._half:])
        dropped = self.total - len(self._head) - len(tail)
        note = f"\n[... {dropped} bytes of worker output dropped ...]\n" if dropped > 0 else ""
        return (bytes(self._head).decode("utf-8", "replace") + note + tail.decode("utf-8", "replace"))

    def close(self, wait_s: float = 1.0):
        self._thread.join(wait_s)
        if not self._thread.is_alive() and self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _module_root(function) -> str | None:
    """The sys.path entry from which ``function``'s module is imported, or None."""
    module = sys.modules.get(getattr(function, "__module__", None) or "")
    file = getattr(module, "__file__", None)
    if not file or module.__name__ == "__main__":
        return None
    root = Path(file).resolve().parent
    depth = module.__name__.count(".") + (1 if Path(file).name == "__init__.py" else 0)
    for _ in range(depth):
        root = root.parent
    return str(root)


def _work_name(function, args) -> str:
    """The name to show for work run in the worker: the function's, or where it is a private
    adapter (a leading underscore) that calls another function, the first public callable it gets."""
    for candidate in (function, *args):
        name = getattr(candidate, "__name__", "")
        if callable(candidate) and name and not name.startswith("_"):
            return name
    return getattr(function, "__name__", "a function").lstrip("_") or "a function"


_FOLDER_PREFIX = "casapeak_worker_pid"


def _remove_folders_of_ended_callers() -> None:
    """Remove worker folders left in the temp folder by callers that were killed (SIGKILL leaves
    no chance to clean up; their workers died with them by PDEATHSIG)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{_FOLDER_PREFIX}*_*"):
        pid = folder.name[len(_FOLDER_PREFIX):].split("_", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except PermissionError:  # alive, another user's
            pass


def _private_copy(info, folder: Path) -> Path:
    """``info``'s archive copied into ``folder`` (made here, mode 0700; the copy read-only), its
    SHA-256 checked against the one the archive checks saw: the worker reads this copy only, so a
    file swapped at the original path later changes nothing."""
    from casapeak.exceptions import FMUArchiveError
    from casapeak.fmu.archive import file_sha256

    folder.mkdir(mode=0o700)
    copy = folder / Path(info.path).name
    try:
        shutil.copyfile(info.path, copy)
    except OSError as err:
        raise FMUArchiveError(f"FMU {str(info.path)!r} could not be copied for the worker: {err.strerror}") from None
    os.chmod(copy, 0o400)
    if file_sha256(copy) != info.sha256:
        raise FMUArchiveError(f"FMU {str(info.path)!r} changed after it was checked (its SHA-256 differs from "
                              f"{info.sha256}); check it again")
    return copy


def _readable_roots(fmu_folder: Path) -> list[str]:
    """What the worker may read besides its own folder: the FMU's read-only folder, the Python
    installation, the caller's import folders (without the working folder), the casapeak package
    and the compiled sample loop's cache; never the home folder itself (see
    :func:`casapeak.fmu.sandbox.readable_roots`)."""
    from casapeak.fmu import sandbox

    import casapeak

    python = {sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix}
    package = str(Path(casapeak.__file__).resolve().parent)
    return [str(fmu_folder)] + sandbox.readable_roots([*sorted(python), *_caller_paths(), package, str(cache_dir())])


def _caller_paths() -> list[str]:
    """The caller's sys.path without the working folder (a module planted there must not load)."""
    cwd = os.getcwd()
    return [p for p in sys.path if p and os.path.abspath(p) != cwd]


class WorkerSession:
    """A :class:`~casapeak.fmu.session.LocalSession` living in a contained child process.

    Parameters
    ----------
    info : ArchiveInfo
        Checked archive (the worker re-verifies its SHA-256 before extracting).
    max_unpacked_bytes : int
        Extraction limit, bytes (also the worker's largest file, ``RLIMIT_FSIZE``).
    timeout_s : float
        Time limit of each request (load, linearise, run), in seconds; the worker is killed past it.
    memory_limit_bytes : int
        ``RLIMIT_AS`` of the worker (hard), in bytes.
    max_message_bytes : int
        Largest reply accepted from the worker, in bytes.
    log_limit_bytes : int
        Worker output kept, in bytes (the rest is dropped with a note).
    sandbox : bool
        Apply no_new_privs, Landlock and seccomp where the kernel has them (resource limits,
        isolation and process-group handling apply always).
    show_output : bool, optional
        Errors carry a short escaped excerpt of the worker's output (``fmu_output``); default:
        whether the caller is inside :func:`showing_fmu_output`.

    Attributes
    ----------
    protections : list of dict
        What the worker reported as applied: ``name``, ``active``, ``detail`` each.
    pid : int or None
        Process id of the running worker.
    folder : str or None
        The worker's own folder, removed by :meth:`close`: ``fmu/`` holds the checked private copy
        of the FMU that the worker reads (read-only to it), ``work/`` is all it may write
        (extraction, ``TMPDIR``, ``HOME``).
    """

    def __init__(self, info, max_unpacked_bytes: int, timeout_s: float = 60.0,
                 memory_limit_bytes: int = DEFAULT_MEMORY_LIMIT_BYTES,
                 max_message_bytes: int = wire.DEFAULT_MAX_MESSAGE_BYTES,
                 log_limit_bytes: int = DEFAULT_LOG_LIMIT_BYTES, sandbox: bool = True,
                 show_output: bool | None = None):
        self.info = info
        self.label = str(info.path)
        self.max_unpacked_bytes = int(max_unpacked_bytes)
        self.timeout_s = float(timeout_s)
        self.memory_limit_bytes = int(memory_limit_bytes)
        self.max_message_bytes = int(max_message_bytes)
        self.log_limit_bytes = int(log_limit_bytes)
        self.sandbox = bool(sandbox)
        self.show_output = _SHOWING_OUTPUT["on"] if show_output is None else bool(show_output)
        self.protections: list[dict] = []
        self.returncode = None
        self.start_time_s = None
        #: callable(dict) given each progress update {id, desc, done, total, closed} of work run in
        #: the worker; None: tqdm bars on a terminal, nothing otherwise
        self.progress = None
        self._bars = {}
        self._proc = None
        self._sock = None
        self._pidfd = None
        self._output = None
        self.folder = None
        self._fmu_copy = None
        self._start()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    # -- process management ------------------------------------------------------------------
    def _start(self):
        t0 = time.perf_counter()
        # The worker extracts the FMU below this folder and the caller removes it, also when the
        # worker was killed or crashed and could not clean up after itself.
        if self.folder is None:
            _remove_folders_of_ended_callers()
            self.folder = tempfile.mkdtemp(prefix=f"{_FOLDER_PREFIX}{os.getpid()}_")
            self._fmu_copy = _private_copy(self.info, Path(self.folder) / "fmu")
        work = Path(self.folder) / "work"
        shutil.rmtree(work, ignore_errors=True)  # from a worker that died
        work.mkdir(mode=0o700)
        parent, child = socket.socketpair()
        out_read, out_write = os.pipe()
        env = {k: os.environ[k] for k in _KEPT_ENVIRONMENT if k in os.environ}
        env.update(TMPDIR=str(work), HOME=str(work), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", PYTHONIOENCODING="utf-8",
                   # the caller's cache (the compiled sample loop): readable, not writable, there
                   CASAPEAK_CACHE=str(cache_dir()))
        settings = {"folder": str(work), "parent_pid": os.getpid(), "memory_limit_bytes": self.memory_limit_bytes,
                    "file_size_limit_bytes": max(self.max_unpacked_bytes, 1 << 20), "open_files": _OPEN_FILES,
                    "sandbox": self.sandbox, "readable": _readable_roots(self._fmu_copy.parent)}
        root = str(Path(__file__).resolve().parents[2])
        # The package's own folder only while casapeak itself is imported; then the interpreter's.
        bootstrap = (f"import sys; sys.path.insert(0, {root!r}); import casapeak.fmu.worker as w; "
                     f"sys.path.remove({root!r}); w.main()")
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-I", "-B", "-c", bootstrap, str(child.fileno()), json.dumps(settings)],
                pass_fds=[child.fileno()], stdin=subprocess.DEVNULL, stdout=out_write, stderr=out_write,
                env=env, close_fds=True, start_new_session=True)  # the caller's folder: its relative paths hold
        except BaseException:
            parent.close()
            os.close(out_read)
            raise
        finally:
            child.close()
            os.close(out_write)
        self.returncode = None
        self._sock = parent
        self._output = _OutputTail(out_read, self.log_limit_bytes)
        try:
            self._pidfd = os.pidfd_open(self._proc.pid)
        except (AttributeError, OSError):  # not Linux >= 5.3: a dead worker is found by its socket
            self._pidfd = None
        try:
            hello = self._exchange(None, "starting the worker")
            self.protections = _checked_protections(hello)
            copy = dataclasses.replace(self.info, path=self._fmu_copy)
            self._exchange(("load", (copy, self.max_unpacked_bytes, str(work), self.label), []), "loading the FMU")
        except BaseException:
            self.close()
            raise
        self.start_time_s = time.perf_counter() - t0

    def stderr_tail(self) -> str:
        """The last worker output kept (at most 2000 characters), as the FMU printed it: for a
        person who asked for it, never for a message or a results file (see :meth:`_tail_note`)."""
        if self._output is None:
            return ""
        return self._output.text()[-_STDERR_TAIL_BYTES:].strip()

    def _tail_note(self) -> str:
        """What an error says of the worker's output: only how much there was. What a hostile FMU
        prints (a file it read, the environment) stays out of messages and of the manifest; with
        ``show_output`` the error carries a short escaped excerpt in its ``fmu_output`` attribute,
        which the command line prints (``--show-fmu-output``) and no results file records."""
        total = self._output.total if self._output is not None else 0
        if not total:
            return ""
        return (f"; the worker printed {total} bytes of output (not shown: it is the FMU's text; "
                f"--show-fmu-output shows an excerpt)")

    def _with_output(self, error: BaseException) -> BaseException:
        """``error`` with the excerpt of the worker's output as ``error.fmu_output`` when asked for."""
        if self.show_output:
            error.fmu_output = visible_text(self.stderr_tail()[-OUTPUT_EXCERPT_CHARS:])
        return error

    def _alive(self) -> bool:
        return self._proc is not None and self.returncode is None

    def _end_group(self, kill: bool):
        """End the worker's process group and reap the worker; return (status, maxrss bytes)."""
        proc = self._proc
        if proc is None or self.returncode is not None:
            return None, 0
        if not kill:  # the worker closed its end: give it a moment to exit by itself
            deadline = time.monotonic() + _EXIT_GRACE_S
            while time.monotonic() < deadline and os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG
                                                            | os.WNOWAIT) is None:
                time.sleep(0.01)
        # Kill the group while the (possibly zombie) leader still holds its id, then reap the leader.
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except ChildProcessError:
            status, usage = None, None
        proc.returncode = self.returncode = os.waitstatus_to_exitcode(status) if status is not None else -1
        self._drop_connection()
        scale = 1 if sys.platform == "darwin" else 1024  # ru_maxrss: bytes on macOS, KiB on Linux
        return status, (usage.ru_maxrss * scale if usage is not None else 0)

    def _drop_connection(self):
        for closer in (self._sock, ):
            if closer is not None:
                try:
                    closer.close()
                except OSError:
                    pass
        self._sock = None
        if self._pidfd is not None:
            os.close(self._pidfd)
            self._pidfd = None
        if self._output is not None:
            self._output.close()

    def _exchange(self, request, what: str):
        """Send ``request`` (None: only wait for the worker's greeting) and return the decoded reply."""
        # No FMU code runs before the greeting (only the interpreter's imports): a slow, busy
        # machine gets a minute for it whatever the FMU's own time limit.
        limit_s = self.timeout_s if request is not None else max(self.timeout_s, _START_LIMIT_S)
        deadline = time.monotonic() + limit_s
        try:
            if request is not None:
                op, args, paths = request
                payload = np.frombuffer(pickle.dumps((op, args), protocol=pickle.HIGHEST_PROTOCOL), dtype=np.uint8)
                forward = self.progress is not None or sys.stderr.isatty()
                wire.write_frame(self._sock, "request", {"paths": paths, "progress": forward}, [payload],
                                 deadline=deadline)
            expect = {"hello"} if request is None else {"ok", "error", "progress"}
            while True:
                kind, body, arrays = wire.read_frame(self._sock, deadline, self.max_message_bytes,
                                                     watch_fd=self._pidfd, expect=expect)
                if kind == "progress":
                    self._progress(wire.decode(body, arrays))
                    continue
                break
            if kind == "error":
                fields = wire.decode(body, arrays)
                error = _decode_exception(fields, self.label)
                if fields["name"] == "MemoryError":
                    raise MemoryError(str(error))
                raise error
            value = wire.decode(body, arrays)
        except wire.DeadlineError:
            self._end_group(kill=True)
            raise self._with_output(FMUTimeoutError(
                f"FMU {self.label!r} did not finish {what} within the time limit of {limit_s:g} s "
                f"(timeout_s); the worker process was killed{self._tail_note()}")) from None
        except (wire.PeerGone, OSError):
            status, maxrss = self._end_group(kill=False)
            how = _describe_exit(status) if status is not None else "ended"
            memory = ""
            if maxrss >= 0.5 * self.memory_limit_bytes:
                memory = (f"; its peak resident memory was {maxrss / 2**20:.0f} MiB against the memory limit "
                          f"of {self.memory_limit_bytes / 2**20:.0f} MiB (RLIMIT_AS): runaway memory use hit the limit")
            raise self._with_output(FMUCrashError(f"FMU {self.label!r} crashed while {what}: the worker process "
                                                  f"{how}{memory}{self._tail_note()}")) from None
        except (KeyboardInterrupt, SystemExit):  # Ctrl-C or SIGTERM in the caller: no worker outlives it
            self._end_group(kill=True)
            raise
        except wire.ProtocolError as err:
            self._end_group(kill=True)
            raise self._with_output(FMUProtocolError(
                f"FMU {self.label!r}: the worker sent a malformed reply while {what} ({err}); nothing of it was "
                f"used and the worker process was killed{self._tail_note()}")) from None
        if request is None:
            return value
        if not (isinstance(value, dict) and set(value) == {"result", "warnings"}):
            self._end_group(kill=True)
            raise FMUProtocolError(f"FMU {self.label!r}: the worker sent a reply without result and warnings "
                                   f"while {what}; the worker process was killed")
        for entry in value["warnings"] if isinstance(value["warnings"], list) else []:
            if isinstance(entry, (list, tuple)) and len(entry) == 2 and all(isinstance(e, str) for e in entry):
                warnings.warn(entry[1], _WARNING_CATEGORIES.get(entry[0], RuntimeWarning), stacklevel=4)
        return value["result"]

    def _progress(self, update):
        update = _checked_progress(update)
        if self.progress is not None:
            self.progress(update)
            return
        if not sys.stderr.isatty():
            return
        from tqdm.auto import tqdm

        bar = self._bars.get(update["id"])
        if bar is None:
            bar = self._bars[update["id"]] = tqdm(total=update["total"], desc=update["desc"], leave=False,
                                                  unit_scale=True)
        bar.update(update["done"] - bar.n)
        if update["closed"]:
            bar.close()
            del self._bars[update["id"]]

    def _close_bars(self):
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()

    def _request(self, op: str, *args, what: str, paths=()):
        if not self._alive():
            self._start()
        try:
            return self._exchange((op, args, list(paths)), what)
        except MemoryError:
            raise FMUCrashError(f"FMU {self.label!r} ran out of memory while {what}: the memory limit is "
                                f"{self.memory_limit_bytes / 2**20:.0f} MiB (RLIMIT_AS)") from None
        finally:
            self._close_bars()

    # -- the session interface ---------------------------------------------------------------
    def ping(self) -> str:
        return self._request("ping", what="answering a ping")

    @shared_parameters(linearise_request=wire.LINEARISE_REQUEST)
    def linearise(self, request: dict):
        """Linearise in the worker (:meth:`casapeak.fmu.session.LocalSession.linearise`).

        Parameters
        ----------
        {{linearise_request}}

        Raises
        ------
        FMUTimeoutError, FMUCrashError, FMUProtocolError
            If the worker passes the time limit, dies or sends a malformed reply (it is then
            killed and restarted on the next request); errors raised in the worker come back as
            their casapeak type.
        """
        return self._request("linearise", request, what="linearising")

    def run(self, function, args=(), kwargs=None, what: str | None = None):
        """Run ``function(context, *args, **kwargs)`` in the worker; ``what`` names the work in errors.

        Parameters
        ----------
        function : callable
            A module-level function (importable by name in the worker), called with a
            :class:`~casapeak.fmu.session.FMUContext` first; its result must be data the wire
            carries (:mod:`casapeak.fmu.wire`).
        args : tuple, optional
            Further positional arguments (picklable).
        kwargs : dict, optional
            Keyword arguments (picklable).
        what : str, optional
            What the work is, for error messages (default ``"running <function name>"``).

        Raises
        ------
        FMUTimeoutError, FMUCrashError, FMUProtocolError
            As :meth:`linearise`.
        """
        name = what or f"running {_work_name(function, args)}"
        roots = [r for r in [_module_root(function)] if r] + _caller_paths()
        return self._request("run", function, tuple(args), dict(kwargs or {}), what=name, paths=roots)

    def close(self):
        """End the worker (politely, then its whole process group) and remove its folder."""
        if self._alive() and self._sock is not None:
            try:
                payload = np.frombuffer(pickle.dumps(("close", ())), dtype=np.uint8)
                deadline = time.monotonic() + min(5.0, self.timeout_s)
                wire.write_frame(self._sock, "request", {"paths": []}, [payload], deadline=deadline)
                wire.read_frame(self._sock, deadline, 1 << 16, watch_fd=self._pidfd, expect={"ok"})
            except (wire.ProtocolError, OSError):
                pass
        if self._alive():
            self._end_group(kill=False)
        self._drop_connection()
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# --- the worker side ---------------------------------------------------------------------------------
def _send(sock, kind: str, value) -> None:
    body, buffers = wire.encode(value)
    wire.write_frame(sock, kind, body, buffers)


class _ForwardingBar:
    """Stands in for tqdm inside the worker: sends ``{id, desc, done, total, closed}`` to the
    caller (at most ten a second per bar), which draws the bar on its own terminal."""

    channel = None
    _count = 0
    _min_interval_s = 0.1

    def __init__(self, iterable=None, total=None, desc=None, disable=False, **_):
        type(self)._count += 1
        self.id = type(self)._count
        self.iterable = iterable
        self.total = total if total is not None or iterable is None or not hasattr(iterable, "__len__") \
            else len(iterable)
        self.desc = str(desc or "")
        self.disable = bool(disable)
        self.n = 0
        self._sent = 0.0
        self._closed = False

    def _report(self, force: bool = False):
        now = time.monotonic()
        if self.disable or self.channel is None or (not force and now - self._sent < self._min_interval_s):
            return
        self._sent = now
        try:
            _send(self.channel, "progress", {"id": self.id, "desc": self.desc, "done": self.n, "total": self.total,
                                             "closed": self._closed})
        except OSError:
            self.disable = True

    def update(self, n=1):
        self.n += n
        self._report()

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update()

    def close(self):
        if not self._closed:
            self._closed = True
            self._report(force=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_description(self, desc=None, refresh=True):
        self.desc = str(desc or "")

    def set_postfix_str(self, s="", refresh=True):
        pass

    def refresh(self):
        self._report(force=True)

    @staticmethod
    def write(text, file=None, end="\n"):
        print(text, end=end, file=sys.stderr)


class _TerminalLike:
    """sys.stderr as seen by work that draws bars only on a terminal: the caller has one."""

    def __init__(self, stream):
        self._stream = stream

    def isatty(self):
        return True

    def __getattr__(self, name):
        return getattr(self._stream, name)


class _ForwardedProgress:
    """While active, ``tqdm`` bars of the work run here are forwarded to the caller."""

    def __init__(self, sock, active: bool):
        self.sock, self.active = sock, active

    def __enter__(self):
        if self.active:
            import tqdm
            import tqdm.auto

            self._saved = (tqdm.tqdm, tqdm.auto.tqdm, sys.stderr)
            _ForwardingBar.channel = self.sock
            tqdm.tqdm = tqdm.auto.tqdm = _ForwardingBar
            sys.stderr = _TerminalLike(sys.stderr)
        return self

    def __exit__(self, *exc):
        if self.active:
            import tqdm
            import tqdm.auto

            tqdm.tqdm, tqdm.auto.tqdm, sys.stderr = self._saved


def _error_body(exc: BaseException) -> dict:
    return {"name": type(exc).__name__, "message": str(exc), "problems": [str(p) for p in getattr(exc, "problems", [])]}


def main(argv=None):
    """Worker loop: apply the protections, greet the caller, then serve its requests until close.

    Parameters
    ----------
    argv : list of str, optional
        ``[<socket fd>, <settings JSON>]`` as :class:`WorkerSession` starts the worker; None reads
        ``sys.argv[1:]``.
    """
    argv = sys.argv[1:] if argv is None else argv
    fd, settings = int(argv[0]), json.loads(argv[1])
    from casapeak.fmu import sandbox

    sandbox.die_with_parent(signal.SIGKILL)
    if os.getppid() != settings["parent_pid"]:  # the caller ended before the line above
        os._exit(1)
    protections = []
    if settings["sandbox"]:
        # Namespaces and Landlock need (or cover only threads after) a single thread: both now.
        threads = len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else 1
        if threads == 1:
            protections += sandbox.apply_namespaces()
            # a new user namespace clears the parent-death signal: ask for it again
            sandbox.die_with_parent(signal.SIGKILL)
            if os.getppid() != settings["parent_pid"]:
                os._exit(1)
        protections.append(sandbox.apply_no_new_privs())
        protections.append(sandbox.apply_landlock(settings["folder"], settings["readable"]) if threads == 1
                           else sandbox.Protection("landlock", False,
                                                   f"not applied: the worker already runs {threads} threads"))
    sock = socket.socket(fileno=fd)
    from casapeak.fmu.session import LocalSession  # imports numpy/fmpy before the limits apply

    protections += sandbox.apply_rlimits(settings["memory_limit_bytes"], settings["file_size_limit_bytes"],
                                         settings["open_files"])
    if settings["sandbox"]:
        protections.append(sandbox.apply_seccomp())
    else:
        protections.append(sandbox.Protection("sandbox", False, "turned off by the caller"))
    _send(sock, "hello", {"protections": [p.as_dict() for p in protections], "pid": os.getpid()})
    session = None
    while True:
        try:
            _, body, arrays = wire.read_frame(sock, time.monotonic() + 1e9, expect={"request"})
        except (wire.PeerGone, OSError):
            break
        for path in body["paths"]:  # after the interpreter's own entries: they win over same-named modules
            if path not in sys.path:
                sys.path.append(path)
        try:
            op, args = pickle.loads(arrays[0].tobytes())  # from the caller, which this process trusts
        except Exception as exc:
            _send(sock, "error", {"name": "FMUError", "message": f"the worker could not read the request: "
                                  f"{type(exc).__name__}: {exc}", "problems": []})
            continue
        if op == "close":
            if session is not None:
                session.close()
            _send(sock, "ok", {"result": None, "warnings": []})
            break
        with warnings.catch_warnings(record=True) as caught, _ForwardedProgress(sock, bool(body.get("progress"))):
            warnings.simplefilter("always")
            try:
                if op == "load":
                    session = LocalSession(args[0], args[1], destination=args[2], label=args[3])
                    result = None
                else:
                    result = getattr(session, op)(*args)
                kind, value = "ok", {"result": result,
                                     "warnings": [(type(w.message).__name__, str(w.message)) for w in caught]}
            except BaseException as exc:  # every failure goes back to the caller, typed
                kind, value = "error", _error_body(exc)
        try:
            _send(sock, kind, value)
        except wire.EncodeError as exc:  # e.g. a result of run() the protocol cannot carry
            _send(sock, "error", {"name": "FMUError", "message": f"the worker could not send back the result of "
                                  f"{op!r}: {exc}", "problems": []})
        except OSError:
            break
    try:
        sock.close()
    except OSError:  # the FMU closed it already
        pass


if __name__ == "__main__":
    main()
