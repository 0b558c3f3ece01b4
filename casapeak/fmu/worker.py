"""Run an FMU in a separate worker process, with a time limit and a memory limit.

An FMU is untrusted native code: a segfault, an abort, a hang or a runaway allocation inside it
must end a worker, never the caller. :class:`WorkerSession` starts ``python -c "from casapeak.fmu.worker import main; main()"`` as a child process (a fresh interpreter, like multiprocessing's 'spawn'),
talks to it over a private socket pair with pickled messages (the FMU's own prints go to a log
file, never into the protocol), and waits for each answer at most ``timeout_s`` seconds. In the
worker, ``RLIMIT_AS`` caps the address space (so a runaway allocation fails there) and
``RLIMIT_CORE`` = 0 stops crash dumps. When the worker dies, ``os.wait4`` gives its exit status
and peak resident memory, from which the error names what happened: the signal (SIGSEGV,
SIGABRT, ...), the exit code, the time limit or the memory limit.

The worker is started once per :class:`~casapeak.fmu.model.FMUModel` (that start-up is the main
cost of isolation: see ``benchmarks/bench_linearise.py``) and restarted after a crash.
"""

from __future__ import annotations

import builtins
import os
import pickle
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from multiprocessing.connection import Connection
from pathlib import Path

from casapeak import exceptions as _exc
from casapeak.exceptions import FMUCrashError, FMUTimeoutError

#: Default address-space limit of a worker, in bytes.
DEFAULT_MEMORY_LIMIT_BYTES = 2 << 30
_STDERR_TAIL_BYTES = 2000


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


def _encode_exception(exc: BaseException):
    return ("error", type(exc).__name__, str(exc), list(getattr(exc, "problems", [])))


def _decode_exception(name: str, text: str, problems: list, label: str):
    cls = getattr(_exc, name, None)
    if isinstance(cls, type) and issubclass(cls, _exc.CasapeakError):
        if issubclass(cls, _exc.ProblemListMixin):
            err = cls(text.split("\n", 1)[0], problems)
        else:
            err = cls(text)
        return err
    # anything else is a bug or an unexpected failure in the worker: say where it came from
    return _exc.FMUError(f"FMU {label!r}: the worker raised {name}: {text}")


class WorkerSession:
    """A :class:`~casapeak.fmu.session.LocalSession` living in a child process.

    Parameters
    ----------
    info : ArchiveInfo
        Checked archive (the worker re-verifies its SHA-256 before extracting).
    max_unpacked_bytes : int
        Extraction limit, bytes.
    timeout_s : float
        Time limit of each request (load, linearise), in seconds; the worker is killed past it.
    memory_limit_bytes : int
        ``RLIMIT_AS`` of the worker, in bytes.
    """

    def __init__(self, info, max_unpacked_bytes: int, timeout_s: float = 60.0,
                 memory_limit_bytes: int = DEFAULT_MEMORY_LIMIT_BYTES):
        self.info = info
        self.label = str(info.path)
        self.max_unpacked_bytes = max_unpacked_bytes
        self.timeout_s = float(timeout_s)
        self.memory_limit_bytes = int(memory_limit_bytes)
        self._proc = None
        self._conn = None
        self._log = None
        self.start_time_s = None
        # The worker extracts the FMU below this folder and the caller removes it, also when the
        # worker was killed or crashed and could not clean up after itself.
        self._tmp = tempfile.mkdtemp(prefix="casapeak_worker_")
        self._start()

    # -- process management ------------------------------------------------------------------
    def _start(self):
        t0 = time.perf_counter()
        self._remove_log()
        parent, child = socket.socketpair()
        if self._tmp is None:  # closed after a failed restart: a new folder
            self._tmp = tempfile.mkdtemp(prefix="casapeak_worker_")
        for leftover in Path(self._tmp).glob("casapeak_fmu_*"):  # from a worker that died
            shutil.rmtree(leftover, ignore_errors=True)
        self._log = tempfile.NamedTemporaryFile(prefix="worker_", suffix=".log", dir=self._tmp, delete=False)
        env = dict(os.environ)
        # like multiprocessing's 'spawn': the caller's sys.path, so that functions given to run()
        # are importable in the worker by their module name
        paths = [str(Path(__file__).resolve().parents[2])] + [p or os.getcwd() for p in sys.path]
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        env.setdefault("OMP_NUM_THREADS", "1")
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", "from casapeak.fmu.worker import main; main()",
                 str(child.fileno()), str(self.memory_limit_bytes)],
                pass_fds=[child.fileno()], stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log,
                env=env, close_fds=True)
        finally:
            child.close()
        self._conn = Connection(parent.detach())
        try:
            self._request("load", self.info, self.max_unpacked_bytes, self._tmp, what="loading the FMU")
        except BaseException:
            self.close()
            raise
        self.start_time_s = time.perf_counter() - t0

    def _stderr_tail(self) -> str:
        try:
            with open(self._log.name, "rb") as f:
                f.seek(0, os.SEEK_END)
                size = f.tell()
                f.seek(max(0, size - _STDERR_TAIL_BYTES))
                text = f.read().decode("utf-8", "replace").strip()
        except OSError:
            return ""
        return f"; last output of the worker:\n{text}" if text else ""

    def _reap(self, kill: bool):
        """Wait for the worker to end (killing it first if asked); return (status, maxrss bytes)."""
        proc = self._proc
        if proc is None or proc.returncode is not None:
            return None, 0
        if kill:
            try:
                proc.kill()
            except ProcessLookupError:
                pass
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except ChildProcessError:
            proc.returncode = -1
            return None, 0
        proc.returncode = os.waitstatus_to_exitcode(status)
        scale = 1 if sys.platform == "darwin" else 1024  # ru_maxrss: bytes on macOS, KiB on Linux
        return status, usage.ru_maxrss * scale

    def _request(self, op: str, *args, what: str):
        if self._proc is None or self._proc.returncode is not None:
            self._restart()
        try:
            self._conn.send((op, args))
            ready = self._conn.poll(self.timeout_s)
        except (OSError, EOFError):
            ready = True  # the worker is gone; recv below finds out
        if not ready:
            self._reap(kill=True)
            self._drop_connection()
            raise FMUTimeoutError(
                f"FMU {self.label!r} did not finish {what} within the time limit of {self.timeout_s:g} s "
                f"(timeout_s); the worker process was killed{self._stderr_tail()}")
        try:
            reply = self._conn.recv()
        except (EOFError, OSError, pickle.UnpicklingError):
            status, maxrss = self._reap(kill=False)
            self._drop_connection()
            how = _describe_exit(status) if status is not None else "ended"
            memory = ""
            if maxrss >= 0.5 * self.memory_limit_bytes:
                memory = (f"; its peak resident memory was {maxrss / 2**20:.0f} MiB against the memory limit "
                          f"of {self.memory_limit_bytes / 2**20:.0f} MiB (RLIMIT_AS): runaway memory use hit the limit")
            raise FMUCrashError(f"FMU {self.label!r} crashed while {what}: the worker process {how}"
                                f"{memory}{self._stderr_tail()}") from None
        kind = reply[0]
        if kind == "ok":
            for category_name, message in reply[2]:
                category = getattr(builtins, category_name, RuntimeWarning)
                if not (isinstance(category, type) and issubclass(category, Warning)):
                    category = RuntimeWarning
                warnings.warn(message, category, stacklevel=4)
            return reply[1]
        _, name, text, problems = reply
        if name == "MemoryError":
            raise FMUCrashError(f"FMU {self.label!r} ran out of memory while {what}: the memory limit is "
                                f"{self.memory_limit_bytes / 2**20:.0f} MiB (RLIMIT_AS)")
        raise _decode_exception(name, text, problems, self.label)

    def _drop_connection(self):
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None

    def _restart(self):
        self._drop_connection()
        self._start()

    # -- the session interface ---------------------------------------------------------------
    def ping(self) -> str:
        return self._request("ping", what="answering a ping")

    def linearise(self, request: dict):
        return self._request("linearise", request, what="linearising")

    def run(self, function, args=(), kwargs=None):
        name = getattr(function, "__qualname__", repr(function))
        return self._request("run", function, tuple(args), dict(kwargs or {}), what=f"running {name}")

    def close(self):
        if self._conn is not None and self._proc is not None and self._proc.returncode is None:
            try:
                self._conn.send(("close", ()))
                if self._conn.poll(5.0):
                    self._conn.recv()
            except (OSError, EOFError):
                pass
        self._drop_connection()
        if self._proc is not None and self._proc.returncode is None:
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._reap(kill=True)
        self._remove_log()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def _remove_log(self):
        if self._log is not None:
            self._log.close()
            try:
                os.unlink(self._log.name)
            except OSError:
                pass
            self._log = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _limit_resources(memory_limit_bytes: int):
    try:
        import resource
    except ImportError:  # not on Windows: the time limit still holds
        return
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if memory_limit_bytes > 0:
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = memory_limit_bytes if hard == resource.RLIM_INFINITY else min(memory_limit_bytes, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def main(argv=None):
    """Worker loop; argv: <socket fd> <memory limit bytes>."""
    argv = sys.argv[1:] if argv is None else argv
    fd, memory_limit = int(argv[0]), int(argv[1])
    conn = Connection(fd)
    from casapeak.fmu.session import LocalSession  # imports numpy/fmpy before the limit applies

    _limit_resources(memory_limit)
    session = None
    while True:
        try:
            op, args = conn.recv()
        except EOFError:
            break
        if op == "close":
            if session is not None:
                session.close()
            conn.send(("ok", None, []))
            break
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                if op == "load":
                    session = LocalSession(args[0], args[1], destination=args[2])
                    result = None
                else:
                    result = getattr(session, op)(*args)
                reply = ("ok", result, [(type(w.message).__name__, str(w.message)) for w in caught])
            except BaseException as exc:  # every failure goes back to the caller, typed
                reply = _encode_exception(exc)
        try:
            conn.send(reply)
        except Exception as exc:  # e.g. a result of run() that cannot be pickled
            conn.send(("error", "FMUError", f"the worker could not send back the result of {op!r}: "
                       f"{type(exc).__name__}: {exc}", []))
    conn.close()


if __name__ == "__main__":
    main()
