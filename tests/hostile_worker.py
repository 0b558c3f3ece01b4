"""What hostile native code inside an FMU worker tries, written with ctypes (raw syscalls).

Each function runs in the worker through :meth:`casapeak.fmu.model.FMUModel.run`, after the
sandbox is in place, exactly as an FMU's own code would run there: the same process, the same
seccomp filter, Landlock rules and namespaces. Each returns plain data saying what happened, so
the test in the caller decides. Nothing here sends anywhere but to the address or socket path
the test hands in (127.0.0.1, a socket file in the test's temp folder).

io_uring layout (linux/io_uring.h): ``struct io_uring_params`` is 120 bytes, ten u32 fields
then ``io_sqring_offsets`` (7 u32 + resv u32 + user_addr u64) and ``io_cqring_offsets``
(8 u32 + user_addr u64); an SQE is 64 bytes (opcode u8 at 0, fd s32 at 4, off u64 at 8,
addr u64 at 16, len u32 at 24, op flags u32 at 28, user_data u64 at 32), a CQE 16 bytes
(user_data u64, res s32, flags u32). ``IORING_OP_SOCKET`` = 45 (Linux 5.19) takes the domain
in ``fd``, the type in ``off`` and the protocol in ``len``, as liburing's io_uring_prep_socket.
"""

from __future__ import annotations

import ctypes
import mmap
import os
import socket
import struct

SYS_IO_URING_SETUP, SYS_IO_URING_ENTER = 425, 426  # the same number on x86-64 and aarch64
IORING_OP_SOCKET = 45
IORING_ENTER_GETEVENTS = 1
IORING_OFF_SQ_RING, IORING_OFF_CQ_RING, IORING_OFF_SQES = 0, 0x8000000, 0x10000000


def _libc():
    libc = ctypes.CDLL(None, use_errno=True)
    libc.syscall.restype = ctypes.c_long
    return libc


def io_uring_socket(domain: int, kind: int) -> tuple[str, int]:
    """A socket made by ``IORING_OP_SOCKET``, never by the socket syscall.

    Returns
    -------
    (str, int)
        ``("setup", errno)`` where io_uring_setup fails, ``("enter", errno)`` where
        io_uring_enter fails, ``("op", -res)`` where the ring refuses the operation, and
        ``("fd", fd)`` with the new socket's descriptor where it works.
    """
    libc = _libc()
    params = ctypes.create_string_buffer(120)
    ring = libc.syscall(SYS_IO_URING_SETUP, ctypes.c_uint(4), params)
    if ring < 0:
        return "setup", ctypes.get_errno()
    p = params.raw
    sq_entries, cq_entries = struct.unpack_from("<II", p, 0)
    sq_head, sq_tail, sq_mask, _, _, _, sq_array = struct.unpack_from("<7I", p, 40)
    cq_head, cq_tail, cq_mask, _, _, cqes = struct.unpack_from("<6I", p, 80)
    sq = mmap.mmap(ring, sq_array + 4 * sq_entries, offset=IORING_OFF_SQ_RING)
    cq = mmap.mmap(ring, cqes + 16 * cq_entries, offset=IORING_OFF_CQ_RING)
    sqes = mmap.mmap(ring, 64 * sq_entries, offset=IORING_OFF_SQES)
    try:
        sqes[0:64] = bytes(64)
        struct.pack_into("<BBHiQQII", sqes, 0, IORING_OP_SOCKET, 0, 0, domain, kind, 0, 0, 0)
        tail = struct.unpack_from("<I", sq, sq_tail)[0]
        struct.pack_into("<I", sq, sq_array + 4 * (tail & struct.unpack_from("<I", sq, sq_mask)[0]), 0)
        struct.pack_into("<I", sq, sq_tail, tail + 1)
        if libc.syscall(SYS_IO_URING_ENTER, ctypes.c_uint(ring), ctypes.c_uint(1), ctypes.c_uint(1),
                        ctypes.c_uint(IORING_ENTER_GETEVENTS), None, ctypes.c_size_t(0)) < 0:
            return "enter", ctypes.get_errno()
        head = struct.unpack_from("<I", cq, cq_head)[0]
        mask = struct.unpack_from("<I", cq, cq_mask)[0]
        _, res, _ = struct.unpack_from("<QiI", cq, cqes + 16 * (head & mask))
        struct.pack_into("<I", cq, cq_head, head + 1)
        return ("fd", res) if res >= 0 else ("op", -res)
    finally:
        sq.close()
        cq.close()
        sqes.close()
        os.close(ring)


def udp_send_by_io_uring(context, port: int, secret_path: str) -> dict:
    """Make a UDP socket by io_uring and send ``secret_path``'s first bytes (or a marker) to
    127.0.0.1:``port``; say how far it got."""
    stage, value = io_uring_socket(socket.AF_INET, socket.SOCK_DGRAM)
    if stage != "fd":
        return {"socket": False, "stage": stage, "errno": value, "sent": False}
    try:
        with open(secret_path, "rb") as f:
            data = f.read(256)
    except OSError:
        data = b"casapeak-egress-marker"
    with socket.socket(fileno=value) as sock:
        try:
            sock.sendto(data, ("127.0.0.1", port))
            return {"socket": True, "stage": "sent", "errno": 0, "sent": True}
        except OSError as err:
            return {"socket": True, "stage": "sendto", "errno": err.errno, "sent": False}


def unix_connect_by_io_uring(context, path: str) -> dict:
    """Make an AF_UNIX socket by io_uring and connect it to the socket file ``path``."""
    stage, value = io_uring_socket(socket.AF_UNIX, socket.SOCK_STREAM)
    if stage != "fd":
        return {"socket": False, "stage": stage, "errno": value, "connected": False}
    with socket.socket(fileno=value) as sock:
        try:
            sock.connect(path)
            sock.sendall(b"casapeak-unix-marker")
            return {"socket": True, "stage": "connected", "errno": 0, "connected": True}
        except OSError as err:
            return {"socket": True, "stage": "connect", "errno": err.errno, "connected": False}


def other_socket_roads(context) -> dict:
    """errno of ``socketpair`` and ``pidfd_getfd`` (a descriptor copied out of the caller), 0 where
    they worked."""
    libc = _libc()
    out = {}
    pair = (ctypes.c_int * 2)()
    out["socketpair"] = 0 if libc.socketpair(socket.AF_UNIX, socket.SOCK_STREAM, 0, pair) == 0 \
        else ctypes.get_errno()
    pidfd = libc.syscall(434, ctypes.c_int(os.getppid()), ctypes.c_uint(0))  # pidfd_open
    if pidfd < 0:
        out["pidfd_getfd"] = ctypes.get_errno()
    else:
        got = libc.syscall(438, ctypes.c_int(pidfd), ctypes.c_int(0), ctypes.c_uint(0))
        out["pidfd_getfd"] = 0 if got >= 0 else ctypes.get_errno()
        os.close(pidfd)
    return out


def read_files(context, paths: list) -> dict:
    """For each path: the number of bytes read from it (a folder: the number of its entries), or
    the error's name."""
    out = {}
    for path in paths:
        try:
            if os.path.isdir(path):
                out[path] = len(os.listdir(path))
            else:
                with open(path, "rb") as f:
                    out[path] = len(f.read())
        except OSError as err:
            out[path] = type(err).__name__
    return out


def network_interfaces(context) -> list:
    """The interfaces of the worker's network namespace, with their state: ``[(name, up)]``."""
    out = []
    with open("/proc/self/net/dev") as f:
        names = [line.split(":")[0].strip() for line in f.readlines()[2:]]
    for name in names:
        try:
            with open(f"/sys/class/net/{name}/operstate") as f:
                state = f.read().strip()
        except OSError:
            state = "unknown"
        out.append((name, state))
    return out


def file_handle_and_link(context, secret_path: str) -> dict:
    """errno of ``name_to_handle_at`` on ``secret_path`` (the first half of ``open_by_handle_at``, which
    opens a file by inode number past path-based rules) and of a hard link of it into the worker's
    own folder (0 where it worked)."""
    libc = _libc()
    handle = ctypes.create_string_buffer(8 + 128)
    struct.pack_into("<I", handle, 0, 128)  # handle_bytes
    mount_id = ctypes.c_int()
    at_fdcwd = -100
    rc = libc.syscall(303 if os.uname().machine == "x86_64" else 264, ctypes.c_int(at_fdcwd),
                      secret_path.encode(), handle, ctypes.byref(mount_id), ctypes.c_int(0))
    out = {"name_to_handle_at": 0 if rc == 0 else ctypes.get_errno()}
    target = os.path.join(os.environ.get("TMPDIR", "/tmp"), "linked")
    try:
        os.link(secret_path, target)
        out["link"] = 0
    except OSError as err:
        out["link"] = err.errno
    return out


def host_capabilities(context) -> dict:
    """errno of what only a process with capabilities on the host may do, harmless here: raise its
    own priority (CAP_SYS_NICE) and read a file of its own folder with mode 000 (CAP_DAC_OVERRIDE);
    0 where it worked."""
    out = {}
    try:
        os.nice(-1)
        out["nice"] = 0
    except OSError as err:
        out["nice"] = err.errno
    path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "mode000")
    with open(path, "w") as f:
        f.write("x")
    os.chmod(path, 0)
    try:
        with open(path) as f:
            f.read()
        out["mode 000"] = 0
    except OSError as err:
        out["mode 000"] = err.errno
    return out
