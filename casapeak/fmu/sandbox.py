"""Operating-system limits on an FMU worker process, each detected and applied at run time.

Defence in depth around the native code of an FMU, applied inside the worker before the FMU's
library is loaded (:func:`casapeak.fmu.worker.main`):

* hard resource limits (soft = hard, so the FMU cannot raise them back): ``RLIMIT_AS`` (memory),
  ``RLIMIT_CORE`` = 0 (no crash dumps), ``RLIMIT_FSIZE`` (largest file), ``RLIMIT_NOFILE``;
* a network namespace of its own (only a loopback interface, down: no address is reachable), in
  a user namespace of its own where the kernel allows one (no capabilities on the host, also for
  a caller that is root);
* ``PR_SET_NO_NEW_PRIVS`` (no set-uid gains; needed by the two below);
* Landlock (Linux >= 5.13): file writes only below the worker's own folder (and ``/dev/null``);
  file reads only there, in the FMU's read-only folder, the Python installation and the system
  libraries (:data:`SYSTEM_READ_PATHS`; not the user's home, not another process's ``/proc``);
  from ABI 4 no TCP bind/connect, from ABI 6 no signals to processes outside the worker;
* a seccomp filter (Linux, x86-64 and aarch64) that makes ``execve``, new processes (``fork``,
  ``clone`` without ``CLONE_THREAD``), new sockets by every road (``socket``, ``socketpair``,
  io_uring, whose ``IORING_OP_SOCKET`` needs no socket syscall, ``pidfd_getfd``),
  ``setrlimit`` / ``prlimit64`` writes, ``ptrace``, ``process_vm_*``, signals to any process but
  the worker itself, namespaces, mounts, file handles, ``bpf`` and a few more kernel interfaces
  fail with ``EPERM``. ``clone3`` answers ``ENOSYS``, so glibc falls back to ``clone``, whose
  flags the filter can read; threads keep working.

Each step returns a :class:`Protection` record; the worker sends them to the caller, which
reports them (``casapeak info``) and keeps them in the results' provenance. Where the kernel
or platform lacks a protection, it is reported inactive with the reason, and the others hold.

``RLIMIT_NPROC`` is not used: it counts every process and thread of the user (all of root's,
in a container), so no value both blocks a fork and keeps the worker's own threads; the
seccomp filter blocks new processes instead.
"""

from __future__ import annotations

import ctypes
import errno
import os
import platform
import stat
import struct
import sys
from dataclasses import dataclass

__all__ = ["SYSTEM_READ_PATHS", "Protection", "apply_landlock", "apply_namespaces", "apply_no_new_privs", "apply_rlimits",
           "apply_seccomp", "die_with_parent", "landlock_abi", "readable_roots", "seccomp_program"]


# The numpydoc layout of a record class; its fields are one protection's own.
@dataclass(frozen=True)
class Protection:
    """One protection: its name, whether it is active, and what it does or why it is not.

    Attributes
    ----------
    name : str
        The protection (``"landlock"``, ``"seccomp"``, ``"RLIMIT_AS"``, ...).
    active : bool
        Whether it was applied.
    detail : str
        What it does, or why it is not active.
    """

    name: str
    active: bool
    detail: str

    def as_dict(self) -> dict:
        """``{name, active, detail}``, as the worker's greeting carries it."""
        return {"name": self.name, "active": self.active, "detail": self.detail}


def _libc():
    return ctypes.CDLL(None, use_errno=True)


# --- resource limits --------------------------------------------------------------------------------
def apply_rlimits(memory_limit_bytes: int, file_size_limit_bytes: int, open_files: int) -> list[Protection]:
    """Set hard limits (soft = hard): address space, core dumps, file size, open files.

    Each limit is the value asked for, or the existing hard limit where that is lower; core dumps
    are limited to 0.

    Parameters
    ----------
    memory_limit_bytes : int
        ``RLIMIT_AS``, bytes.
    file_size_limit_bytes : int
        ``RLIMIT_FSIZE``: the largest file the process may write, bytes.
    open_files : int
        ``RLIMIT_NOFILE``: the number of open file descriptors.

    Returns
    -------
    list of Protection
        One per limit, inactive (with the reason) where it does not exist or could not be set.
    """
    try:
        import resource
    except ImportError:
        return [Protection("rlimits", False, "no resource limits on this platform (the time limit still holds)")]
    wanted = [("RLIMIT_AS", "address space", memory_limit_bytes), ("RLIMIT_CORE", "core dumps", 0),
              ("RLIMIT_FSIZE", "file size", file_size_limit_bytes), ("RLIMIT_NOFILE", "open files", open_files)]
    out = []
    for name, what, value in wanted:
        res = getattr(resource, name, None)
        if res is None:
            out.append(Protection(name, False, f"{name} does not exist on this platform"))
            continue
        _, hard = resource.getrlimit(res)
        limit = value if hard == resource.RLIM_INFINITY else min(value, hard)
        try:
            resource.setrlimit(res, (limit, limit))
        except (OSError, ValueError) as err:
            out.append(Protection(name, False, f"could not set {name}: {err}"))
            continue
        shown = f"{limit / 2**20:.0f} MiB" if name in ("RLIMIT_AS", "RLIMIT_FSIZE") else str(limit)
        out.append(Protection(name, True, f"{what} limited to {shown} (hard limit)"))
    return out


# --- no_new_privs -----------------------------------------------------------------------------------
_PR_SET_NO_NEW_PRIVS = 38
_PR_GET_NO_NEW_PRIVS = 39
_PR_SET_PDEATHSIG = 1


def apply_no_new_privs() -> Protection:
    if not sys.platform.startswith("linux"):
        return Protection("no_new_privs", False, "Linux only")
    libc = _libc()
    if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        return Protection("no_new_privs", False, f"prctl failed: {os.strerror(ctypes.get_errno())}")
    return Protection("no_new_privs", True, "set-uid and file capabilities give no new privileges")


def die_with_parent(signal_number: int) -> bool:
    """Ask the kernel to send ``signal_number`` to this process when its parent ends (Linux).

    Parameters
    ----------
    signal_number : int
        The signal, e.g. ``signal.SIGKILL``.

    Returns
    -------
    bool
        Whether the kernel accepted it (False off Linux).
    """
    if not sys.platform.startswith("linux"):
        return False
    return _libc().prctl(_PR_SET_PDEATHSIG, signal_number, 0, 0, 0) == 0


# --- namespaces -------------------------------------------------------------------------------------
_CLONE_NEWUSER = 0x10000000
_CLONE_NEWNET = 0x40000000


def apply_namespaces() -> list[Protection]:
    """Move this process into a new network namespace, and a new user namespace where the kernel
    allows one (Linux).

    In the new network namespace there is only a loopback interface, and it is down: no address,
    ``127.0.0.1`` included, can be reached, and abstract Unix sockets are this namespace's own.
    The new user namespace takes every capability on the host away (root in the caller is
    root without privileges here: no ``CAP_DAC_OVERRIDE``, ``CAP_NET_RAW``, ``CAP_SYS_ADMIN``
    on anything outside). It must be called while the process has one thread.

    Returns
    -------
    list of Protection
        ``"network namespace"`` and ``"user namespace"``, each inactive with the reason where the
        kernel refused (a container without the rights, user namespaces turned off).
    """
    if not sys.platform.startswith("linux"):
        return [Protection("network namespace", False, "Linux only"), Protection("user namespace", False, "Linux only")]
    libc = _libc()
    if libc.unshare(_CLONE_NEWUSER | _CLONE_NEWNET) == 0:
        return [Protection("network namespace", True, "a network namespace of its own: only a loopback interface, "
                                                      "down (no address, 127.0.0.1 included, is reachable)"),
                Protection("user namespace", True, "a user namespace of its own: no capabilities on the host")]
    why_user = os.strerror(ctypes.get_errno())
    user = Protection("user namespace", False, f"unshare(CLONE_NEWUSER) failed: {why_user}")
    if libc.unshare(_CLONE_NEWNET) == 0:  # root without user namespaces
        return [Protection("network namespace", True, "a network namespace of its own: only a loopback interface, "
                                                      "down (no address, 127.0.0.1 included, is reachable)"), user]
    why = os.strerror(ctypes.get_errno())
    return [Protection("network namespace", False, f"unshare(CLONE_NEWNET) failed: {why} (seccomp still refuses "
                                                   f"new sockets)"), user]


# --- Landlock ---------------------------------------------------------------------------------------
_SYS_LANDLOCK = {"create_ruleset": 444, "add_rule": 445, "restrict_self": 446}  # same on every arch
_FS_EXECUTE, _FS_WRITE_FILE, _FS_READ_FILE, _FS_READ_DIR = 1 << 0, 1 << 1, 1 << 2, 1 << 3
_FS_RIGHTS_V1 = sum(1 << b for b in range(13))  # execute, read, write, remove, make_*
_FS_READ = _FS_EXECUTE | _FS_READ_FILE | _FS_READ_DIR
_FS_REFER = 1 << 13      # ABI 2
_FS_TRUNCATE = 1 << 14   # ABI 3
#: The rights that may be granted on a file that is not a folder.
_FS_FILE_RIGHTS = _FS_EXECUTE | _FS_WRITE_FILE | _FS_READ_FILE | _FS_TRUNCATE
_NET_TCP = 1 | 2         # ABI 4: bind and connect
_SCOPE_ALL = 1 | 2       # ABI 6: abstract unix sockets and signals
_O_PATH = getattr(os, "O_PATH", 0o10000000)

#: What the system's shared libraries, the dynamic loader, numpy's BLAS and glibc read, readable
#: by the worker besides the Python installation (each only where it exists). ``/proc/self`` is the
#: worker's own ``/proc/<pid>``, resolved in the worker: no other process's entries are readable.
SYSTEM_READ_PATHS = ("/usr/lib", "/usr/lib64", "/usr/lib32", "/usr/local/lib", "/lib", "/lib64",
                     "/usr/share/zoneinfo", "/usr/share/locale", "/usr/share/i18n", "/etc/ld.so.cache",
                     "/etc/ld.so.conf", "/etc/ld.so.conf.d", "/etc/localtime", "/etc/gai.conf",
                     "/dev/null", "/dev/zero", "/dev/urandom", "/dev/random", "/dev/full",
                     "/proc/self", "/proc/cpuinfo", "/proc/meminfo", "/proc/stat", "/proc/sys/vm/overcommit_memory",
                     "/sys/devices/system/cpu", "/sys/devices/system/node", "/sys/fs/cgroup")


def landlock_abi() -> int:
    """The kernel's Landlock ABI version, 0 where there is none."""
    if not sys.platform.startswith("linux"):
        return 0
    libc = _libc()
    libc.syscall.restype = ctypes.c_long
    abi = libc.syscall(_SYS_LANDLOCK["create_ruleset"], None, ctypes.c_size_t(0), ctypes.c_uint32(1))
    return max(0, int(abi))


def _is_inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def readable_roots(paths, home: str | None = None) -> list[str]:
    """``paths`` as real absolute paths, without the user's home, any folder above it, and ``/``.

    The Python installation may live below the home folder (pyenv, a virtual environment): such a
    folder stays; the home folder itself, which would open everything below it, does not.

    Parameters
    ----------
    paths : iterable of str
        Candidate folders or files (missing ones are left out).
    home : str, optional
        The user's home folder (default ``~``).

    Returns
    -------
    list of str
        The paths kept, each once, in the order given.
    """
    home = os.path.realpath(home or os.path.expanduser("~"))
    out = []
    for path in paths:
        if not path or not os.path.exists(path):
            continue
        real = os.path.realpath(path)
        if real == os.sep or _is_inside(home, real) or real in out:
            continue
        out.append(real)
    return out


def apply_landlock(writable_folder: str, readable=()) -> Protection:
    """Allow file writes only below ``writable_folder`` (and to ``/dev/null``), and file reads only
    below it, below ``readable`` and below :data:`SYSTEM_READ_PATHS`, from now on.

    Applies to the calling thread and the threads and processes it starts later, so it must be
    called before any other thread exists.

    Parameters
    ----------
    writable_folder : str
        The one folder (with everything below it) that may be written.
    readable : iterable of str
        Further folders and files that may be read (and executed): the Python installation, the
        FMU's own read-only folder.

    Returns
    -------
    Protection
        Inactive, with the reason, where the kernel has no Landlock or a call fails.
    """
    abi = landlock_abi()
    if abi <= 0:
        return Protection("landlock", False, "the kernel has no Landlock (Linux >= 5.13 with it enabled)")
    libc = _libc()
    libc.syscall.restype = ctypes.c_long
    fs = _FS_RIGHTS_V1 | (_FS_REFER if abi >= 2 else 0) | (_FS_TRUNCATE if abi >= 3 else 0)
    fields = [fs]
    if abi >= 4:
        fields.append(_NET_TCP)
    if abi >= 6:
        fields.append(_SCOPE_ALL)
    attr = ctypes.create_string_buffer(struct.pack(f"<{len(fields)}Q", *fields))
    ruleset = libc.syscall(_SYS_LANDLOCK["create_ruleset"], attr, ctypes.c_size_t(len(attr.raw)), ctypes.c_uint32(0))
    if ruleset < 0:
        return Protection("landlock", False, f"landlock_create_ruleset failed: {os.strerror(ctypes.get_errno())}")
    rules = [(writable_folder, fs), ("/dev/null", _FS_READ_FILE | _FS_WRITE_FILE | (fs & _FS_TRUNCATE))]
    rules += [(path, _FS_READ) for path in (*readable, *SYSTEM_READ_PATHS)]
    try:
        for path, rights in rules:
            try:
                fd = os.open(path, _O_PATH | os.O_CLOEXEC)
            except OSError:
                if path in SYSTEM_READ_PATHS:  # not on this system
                    continue
                return Protection("landlock", False, f"{path} cannot be opened for a rule")
            try:
                if not stat.S_ISDIR(os.fstat(fd).st_mode):
                    rights &= _FS_FILE_RIGHTS
                rule = ctypes.create_string_buffer(struct.pack("<Qi", rights, fd))  # packed, 12 bytes
                if libc.syscall(_SYS_LANDLOCK["add_rule"], ctypes.c_int(ruleset), ctypes.c_int(1), rule,
                                ctypes.c_uint32(0)) != 0:
                    return Protection("landlock", False,
                                      f"landlock_add_rule({path}) failed: {os.strerror(ctypes.get_errno())}")
            finally:
                os.close(fd)
        if libc.syscall(_SYS_LANDLOCK["restrict_self"], ctypes.c_int(ruleset), ctypes.c_uint32(0)) != 0:
            return Protection("landlock", False, f"landlock_restrict_self failed: {os.strerror(ctypes.get_errno())}")
    finally:
        os.close(ruleset)
    extra = (", no TCP bind/connect" if abi >= 4 else "") + (", no signals outside the worker" if abi >= 6 else "")
    return Protection("landlock", True, f"ABI {abi}: file writes only below the worker folder; reads only there, in "
                                        f"the FMU's folder, the Python installation and the system libraries "
                                        f"(not the home folder, no other process's /proc){extra}")


# --- seccomp ----------------------------------------------------------------------------------------
#: Syscalls numbered alike on every architecture (the unified table from Linux 5.1 on): io_uring,
#: whose IORING_OP_SOCKET / IORING_OP_CONNECT make and connect sockets without the socket syscall,
#: the new mount API and pidfd_getfd (which copies a descriptor, e.g. a socket, out of another
#: process).
_GENERIC_NEW = {"io_uring_setup": 425, "io_uring_enter": 426, "io_uring_register": 427, "open_tree": 428,
                "move_mount": 429, "fsopen": 430, "fsconfig": 431, "fsmount": 432, "fspick": 433,
                "pidfd_getfd": 438, "mount_setattr": 442}
# Architecture tag (linux/audit.h), syscall numbers, and the number of the seccomp syscall itself.
_ARCHES = {
    "x86_64": (0xC000003E, {"execve": 59, "execveat": 322, "fork": 57, "vfork": 58, "clone": 56, "clone3": 435,
                            "socket": 41, "setrlimit": 160, "prlimit64": 302, "ptrace": 101,
                            "process_vm_readv": 310, "process_vm_writev": 311, "unshare": 272, "setns": 308,
                            "mount": 165, "bpf": 321, "perf_event_open": 298, "userfaultfd": 323,
                            "keyctl": 250, "kexec_load": 246, "kill": 62, "tkill": 200, "tgkill": 234,
                            "rt_sigqueueinfo": 129, "rt_tgsigqueueinfo": 297, "pidfd_send_signal": 424,
                            "socketpair": 53, "chroot": 161, "pivot_root": 155, "acct": 163, "swapon": 167,
                            "swapoff": 168, "reboot": 169, "iopl": 172, "ioperm": 173, "init_module": 175,
                            "delete_module": 176, "quotactl": 179, "name_to_handle_at": 303,
                            "open_by_handle_at": 304, "kexec_file_load": 320, "add_key": 248, "request_key": 249, "finit_module": 313,
                            **_GENERIC_NEW}, 317),
    "aarch64": (0xC00000B7, {"execve": 221, "execveat": 281, "clone": 220, "clone3": 435, "socket": 198,
                             "setrlimit": 164, "prlimit64": 261, "ptrace": 117,
                             "process_vm_readv": 270, "process_vm_writev": 271, "unshare": 97, "setns": 268,
                             "mount": 40, "bpf": 280, "perf_event_open": 241, "userfaultfd": 282,
                             "keyctl": 219, "kexec_load": 104, "kill": 129, "tkill": 130, "tgkill": 131,
                             "rt_sigqueueinfo": 138, "rt_tgsigqueueinfo": 240, "pidfd_send_signal": 424,
                             "socketpair": 199, "chroot": 51, "pivot_root": 41, "acct": 89, "swapon": 224,
                             "swapoff": 225, "reboot": 142, "init_module": 105, "delete_module": 106,
                             "quotactl": 60, "name_to_handle_at": 264, "open_by_handle_at": 265,
                             "kexec_file_load": 294, "add_key": 217, "request_key": 218, "finit_module": 273,
                             **_GENERIC_NEW}, 277),
}
#: Syscalls that always fail with EPERM: programs, processes, sockets by every road (``socket``,
#: ``socketpair``, io_uring's ring, a descriptor copied out of another process; the worker's socket
#: pair exists already, and a new AF_UNIX socket could reach a daemon's socket file), other
#: processes' memory, namespaces and mounts, file handles (``open_by_handle_at`` opens a file by
#: its inode number, past path-based rules), and kernel interfaces an FMU has no use for.
_DENIED = ("execve", "execveat", "fork", "vfork", "socket", "socketpair", "io_uring_setup", "io_uring_enter",
           "io_uring_register", "pidfd_getfd", "setrlimit", "ptrace", "process_vm_readv", "process_vm_writev",
           "unshare", "setns", "mount", "open_tree", "move_mount", "fsopen", "fsconfig", "fsmount", "fspick",
           "mount_setattr", "chroot", "pivot_root", "name_to_handle_at", "open_by_handle_at", "bpf",
           "perf_event_open", "userfaultfd", "keyctl", "add_key", "request_key", "kexec_load", "kexec_file_load",
           "init_module", "finit_module", "delete_module", "reboot", "swapon", "swapoff", "acct", "quotactl",
           "iopl", "ioperm", "tkill", "pidfd_send_signal")
#: Signal syscalls whose first argument is a process (or, for kill, a group): allowed only
#: towards the worker itself (its pid, which is also its process group as a session leader).
_OWN_SIGNALS = ("kill", "tgkill", "rt_sigqueueinfo", "rt_tgsigqueueinfo")
_LD_ABS_W, _JEQ, _JSET, _JGE, _RET = 0x20, 0x15, 0x45, 0x35, 0x06
_RET_ALLOW, _RET_KILL = 0x7FFF0000, 0x80000000
_NR, _ARCH, _ARG0_LO, _ARG2_LO, _ARG2_HI = 0, 4, 16, 32, 36
_CLONE_THREAD = 0x00010000


def _ret_errno(code: int) -> int:
    return 0x00050000 | code


def _assemble(program) -> bytes:
    """BPF from (code, jt, jf, k) tuples where jt/jf may be label names; ('label', name) marks a place."""
    labels, flat = {}, []
    for item in program:
        if item[0] == "label":
            labels[item[1]] = len(flat)
        else:
            flat.append(item)
    out = b""
    for i, (code, jt, jf, k) in enumerate(flat):
        jt = labels[jt] - i - 1 if isinstance(jt, str) else jt
        jf = labels[jf] - i - 1 if isinstance(jf, str) else jf
        if not (0 <= jt < 256 and 0 <= jf < 256):
            raise ValueError(f"BPF jump at instruction {i} out of range (forward, < 256)")
        out += struct.pack("<HBBI", code, jt, jf, k)
    return out


def seccomp_program(machine: str | None = None, own_pid: int | None = None) -> bytes:
    """The worker's seccomp filter as BPF bytes for ``machine`` (default: this one's); signals
    may go to ``own_pid`` (default: this process) only, so that the FMU cannot signal its caller.

    Parameters
    ----------
    machine : str, optional
        ``platform.machine()`` name of the architecture: ``"x86_64"`` or ``"aarch64"``.
    own_pid : int, optional
        The process id signals may be sent to (also 0 and its own group); default this process.

    Raises
    ------
    KeyError
        For an architecture without a filter.
    """
    machine = machine or platform.machine()
    own = os.getpid() if own_pid is None else int(own_pid)
    arch, nr, _ = _ARCHES[machine]
    eperm, enosys = _ret_errno(errno.EPERM), _ret_errno(errno.ENOSYS)
    p = [(_LD_ABS_W, 0, 0, _ARCH), (_JEQ, 1, 0, arch), (_RET, 0, 0, _RET_KILL), (_LD_ABS_W, 0, 0, _NR)]
    if machine == "x86_64":  # the x32 ABI shares the arch tag: refuse its syscall numbers
        p += [(_JGE, "deny", 0, 0x40000000)]
    for name in _DENIED:
        if name in nr:
            p.append((_JEQ, "deny", 0, nr[name]))
    for name in _OWN_SIGNALS:
        p.append((_JEQ, "signal", 0, nr[name]))
    p += [(_JEQ, "nosys", 0, nr["clone3"]), (_JEQ, "clone", 0, nr["clone"]),
          (_JEQ, "prlimit", 0, nr["prlimit64"]),
          (_RET, 0, 0, _RET_ALLOW),
          # pid_t is an int: the kernel reads the low 32 bits; 0 and -pid are this process's group
          ("label", "signal"), (_LD_ABS_W, 0, 0, _ARG0_LO), (_JEQ, "allow", 0, own), (_JEQ, "allow", 0, 0),
          (_JEQ, "allow", "deny", (-own) & 0xFFFFFFFF),
          ("label", "clone"), (_LD_ABS_W, 0, 0, _ARG0_LO), (_JSET, "allow", "deny", _CLONE_THREAD),
          # prlimit64(pid, resource, new_limit, old_limit): reading (new_limit NULL) only
          ("label", "prlimit"), (_LD_ABS_W, 0, 0, _ARG2_LO), (_JEQ, 0, "deny", 0),
          (_LD_ABS_W, 0, 0, _ARG2_HI), (_JEQ, "allow", "deny", 0),
          ("label", "allow"), (_RET, 0, 0, _RET_ALLOW),
          ("label", "deny"), (_RET, 0, 0, eperm),
          ("label", "nosys"), (_RET, 0, 0, enosys)]  # BPF jumps only forward: targets last
    return _assemble(p)


class _SockFprog(ctypes.Structure):
    _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]


def apply_seccomp() -> Protection:
    """Install the filter of :func:`seccomp_program` on every thread of this process (TSYNC)."""
    machine = platform.machine()
    if not sys.platform.startswith("linux"):
        return Protection("seccomp", False, "Linux only")
    if machine not in _ARCHES:
        return Protection("seccomp", False, f"no filter for the {machine} architecture (x86_64, aarch64 only)")
    libc = _libc()
    libc.syscall.restype = ctypes.c_long
    if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        return Protection("seccomp", False, "no_new_privs, which seccomp needs, could not be set")
    code = seccomp_program(machine)
    buffer = ctypes.create_string_buffer(code, len(code))
    prog = _SockFprog(len(code) // 8, ctypes.cast(buffer, ctypes.c_void_p))
    set_mode_filter, tsync = 1, 1
    rc = libc.syscall(_ARCHES[machine][2], ctypes.c_uint(set_mode_filter), ctypes.c_uint(tsync), ctypes.byref(prog))
    if rc != 0:
        why = os.strerror(ctypes.get_errno()) if rc < 0 else f"thread {rc} could not be synchronised"
        return Protection("seccomp", False, f"the filter was not installed: {why}")
    return Protection("seccomp", True, "execve, new processes, new sockets (socket, socketpair, io_uring, "
                                       "pidfd_getfd), rlimit changes, ptrace, mounts, file handles, signals to "
                                       "other processes and access to their memory fail with EPERM")
