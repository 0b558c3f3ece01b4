"""Operating-system limits on an FMU worker process, each detected and applied at run time.

Defence in depth around the native code of an FMU, applied inside the worker before the FMU's
library is loaded (:func:`casapeak.fmu.worker.main`):

* hard resource limits (soft = hard, so the FMU cannot raise them back): ``RLIMIT_AS`` (memory),
  ``RLIMIT_CORE`` = 0 (no crash dumps), ``RLIMIT_FSIZE`` (largest file), ``RLIMIT_NOFILE``;
* ``PR_SET_NO_NEW_PRIVS`` (no set-uid gains; needed by the two below);
* Landlock (Linux >= 5.13): file writes only below the worker's own folder (and ``/dev/null``);
  from ABI 4 no TCP bind/connect, from ABI 6 no signals to processes outside the worker;
* a seccomp filter (Linux, x86-64 and aarch64) that makes ``execve``, new processes (``fork``,
  ``clone`` without ``CLONE_THREAD``), new sockets of any family, ``setrlimit`` / ``prlimit64``
  writes, ``ptrace``, ``process_vm_*``, signals to any process but the worker itself,
  namespaces, ``mount``, ``bpf`` and a few more kernel interfaces fail with ``EPERM``. ``clone3`` answers ``ENOSYS``, so glibc falls back to
  ``clone``, whose flags the filter can read; threads keep working.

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
import struct
import sys
from dataclasses import dataclass

__all__ = ["Protection", "apply_landlock", "apply_no_new_privs", "apply_rlimits", "apply_seccomp", "die_with_parent",
           "landlock_abi", "seccomp_program"]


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


# --- Landlock ---------------------------------------------------------------------------------------
_SYS_LANDLOCK = {"create_ruleset": 444, "add_rule": 445, "restrict_self": 446}  # same on every arch
_FS_WRITE_FILE = 1 << 1
_FS_RIGHTS_V1 = (1 << 1) | sum(1 << b for b in range(4, 13))  # write, remove, make_*
_FS_REFER = 1 << 13      # ABI 2
_FS_TRUNCATE = 1 << 14   # ABI 3
_NET_TCP = 1 | 2         # ABI 4: bind and connect
_SCOPE_ALL = 1 | 2       # ABI 6: abstract unix sockets and signals
_O_PATH = getattr(os, "O_PATH", 0o10000000)


def landlock_abi() -> int:
    """The kernel's Landlock ABI version, 0 where there is none."""
    if not sys.platform.startswith("linux"):
        return 0
    libc = _libc()
    libc.syscall.restype = ctypes.c_long
    abi = libc.syscall(_SYS_LANDLOCK["create_ruleset"], None, ctypes.c_size_t(0), ctypes.c_uint32(1))
    return max(0, int(abi))


def apply_landlock(writable_folder: str) -> Protection:
    """Allow file writes only below ``writable_folder`` (and to ``/dev/null``) from now on.

    Applies to the calling thread and the threads and processes it starts later, so it must be
    called before any other thread exists.

    Parameters
    ----------
    writable_folder : str
        The one folder (with everything below it) that may be written.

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
    try:
        for path, rights in ((writable_folder, fs), ("/dev/null", fs & (_FS_WRITE_FILE | _FS_TRUNCATE))):
            fd = os.open(path, _O_PATH | os.O_CLOEXEC)
            try:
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
    return Protection("landlock", True, f"ABI {abi}: file writes only below the worker folder{extra}")


# --- seccomp ----------------------------------------------------------------------------------------
# Architecture tag (linux/audit.h), syscall numbers, and the number of the seccomp syscall itself.
_ARCHES = {
    "x86_64": (0xC000003E, {"execve": 59, "execveat": 322, "fork": 57, "vfork": 58, "clone": 56, "clone3": 435,
                            "socket": 41, "setrlimit": 160, "prlimit64": 302, "ptrace": 101,
                            "process_vm_readv": 310, "process_vm_writev": 311, "unshare": 272, "setns": 308,
                            "mount": 165, "bpf": 321, "perf_event_open": 298, "userfaultfd": 323,
                            "keyctl": 250, "kexec_load": 246, "kill": 62, "tkill": 200, "tgkill": 234,
                            "rt_sigqueueinfo": 129, "rt_tgsigqueueinfo": 297, "pidfd_send_signal": 424}, 317),
    "aarch64": (0xC00000B7, {"execve": 221, "execveat": 281, "clone": 220, "clone3": 435, "socket": 198,
                             "setrlimit": 164, "prlimit64": 261, "ptrace": 117,
                             "process_vm_readv": 270, "process_vm_writev": 271, "unshare": 97, "setns": 268,
                             "mount": 40, "bpf": 280, "perf_event_open": 241, "userfaultfd": 282,
                             "keyctl": 219, "kexec_load": 104, "kill": 129, "tkill": 130, "tgkill": 131,
                             "rt_sigqueueinfo": 138, "rt_tgsigqueueinfo": 240, "pidfd_send_signal": 424}, 277),
}
#: Syscalls that always fail with EPERM: programs, processes, sockets (the worker's socket pair
#: exists already; a new AF_UNIX socket could reach a daemon's socket file), other processes'
#: memory, namespaces, and kernel interfaces an FMU has no use for.
_DENIED = ("execve", "execveat", "fork", "vfork", "socket", "setrlimit", "ptrace", "process_vm_readv",
           "process_vm_writev", "unshare", "setns", "mount", "bpf", "perf_event_open", "userfaultfd", "keyctl",
           "kexec_load", "tkill", "pidfd_send_signal")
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
    return Protection("seccomp", True, "execve, new processes, new sockets, rlimit changes, ptrace, signals "
                                       "to other processes and access to their memory fail with EPERM")
