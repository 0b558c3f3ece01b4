"""The data-only protocol between the caller and an FMU worker process.

The worker runs an FMU casapeak cannot vet, so everything it sends is treated as hostile input:
nothing it sends is unpickled, and no read waits without a deadline. A message is one frame::

    b"CPK1" | header length (uint32, big-endian) | JSON header | raw array buffers

The JSON header holds the message ``type`` (one of :data:`MESSAGE_TYPES`), a ``body`` (JSON
values, with tagged objects for tuples, dicts with non-string keys, complex numbers, arrays and
allowlisted casapeak classes) and a ``buffers`` list (``dtype``, ``shape``, ``nbytes`` per
array, in the order the buffers follow). :func:`read_frame` checks the magic, the header size,
every dtype against :data:`DTYPES`, every shape against its byte count and the total size against
``max_bytes`` before it reads a buffer, and each read has a deadline; :func:`decode` rebuilds
objects only of classes in :data:`WIRE_CLASSES`, by importing the class and calling it with its
fields (no ``__reduce__``, no pickle).

Requests from the caller to the worker may carry a pickled function (the worker trusts its
caller); they travel as a frame of type ``"request"`` with one ``uint8`` buffer.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import select
import socket
import struct
import time

import numpy as np

__all__ = ["DTYPES", "MESSAGE_TYPES", "WIRE_CLASSES", "DeadlineError", "EncodeError", "PeerGone",
           "ProtocolError", "decode", "encode", "read_frame", "write_frame", "LINEARISE_REQUEST"]

MAGIC = b"CPK1"

#: The linearisation request as it crosses the wire, in the words of the docstrings of the session
#: interface that takes it (``LocalSession.linearise`` in :mod:`casapeak.fmu.session`, and
#: ``WorkerSession.linearise`` in :mod:`casapeak.fmu.worker`, which hands it on).
LINEARISE_REQUEST = """\
request : dict
    The operating point, validated by :meth:`casapeak.fmu.model.FMUModel.linearise`:
    ``inputs`` and ``outputs`` (names), ``parameters`` (name -> value, set before
    initialisation), ``all_parameters`` (recorded in the metadata), ``states`` (name ->
    value, or None for the initial states), ``input_values`` (name -> value of every
    input), ``method`` (``'auto'``, ``'directional'`` or ``'finite-difference'``),
    ``provides_dd`` (bool), ``t`` (s), ``rel_step`` and ``crosscheck_rtol``."""
_PREFIX = struct.Struct(">4sI")

#: Message types a frame may carry.
MESSAGE_TYPES = frozenset({"hello", "ok", "error", "progress", "request"})

#: Array dtypes a frame may carry (little-endian numbers, booleans, bounded unicode strings).
DTYPES = frozenset({"<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", "<u2", "|u1", "|b1",
                    "<c16", "<c8"})
MAX_UNICODE_CHARS = 4096
MAX_HEADER_BYTES = 16 << 20
MAX_BUFFERS = 100_000
MAX_NDIM = 8
MAX_DEPTH = 64
#: Default limit of one message's total size, in bytes.
DEFAULT_MAX_MESSAGE_BYTES = 1 << 30

#: Classes that may travel as objects: dotted name -> field names passed to the constructor
#: (``None``: the dataclass's own init fields). Extend here when a new result type crosses.
WIRE_CLASSES: dict[str, tuple[str, ...] | None] = {
    "casapeak.fmu.linearise.LinearModel": None,
    "casapeak.scan.simulate.ScanResult": None,
    "casapeak.scan.identify.IdentificationResult": None,
    "casapeak.scan.identify.MultisineDesign": None,
    "casapeak.frd.FRD": ("omega", "response", "inputs", "outputs", "metadata"),
    "casapeak.verification.PlantVerification": None,
    "casapeak.scan.open_loop.OpenLoopIdentification": None,
}


class ProtocolError(Exception):
    """A frame that breaks the protocol (bad magic, size, type, dtype, shape or object)."""


class DeadlineError(ProtocolError):
    """A read that did not complete before its deadline."""


class PeerGone(ProtocolError):
    """The other end closed the connection, or the watched process ended, before a whole frame."""


class EncodeError(TypeError):
    """A value that the protocol cannot carry."""


# --- values <-> JSON body + buffers ----------------------------------------------------------------
def _class_name(cls) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def encode(value) -> tuple[object, list[np.ndarray]]:
    """Split ``value`` into a JSON-able body and a list of arrays (see :data:`WIRE_CLASSES`).

    Parameters
    ----------
    value : object
        None, bools, numbers (numpy scalars and complex included), strings, paths, arrays of
        :data:`DTYPES` or unicode, lists, tuples, dicts and objects of :data:`WIRE_CLASSES`,
        nested at most ``MAX_DEPTH`` levels.

    Returns
    -------
    body : object
        JSON values, with tagged objects for what JSON lacks.
    buffers : list of ndarray
        The arrays the body refers to by index, contiguous and little-endian.

    Raises
    ------
    EncodeError
        For a value of any other type, an array dtype that cannot be sent, or nesting too deep.
    """
    buffers: list[np.ndarray] = []

    def enc(v, depth):
        if depth > MAX_DEPTH:
            raise EncodeError(f"value nested deeper than {MAX_DEPTH} levels")
        if v is None or isinstance(v, (bool, str)):
            return v
        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, (int, np.integer)):
            return int(v)
        if isinstance(v, (float, np.floating)):
            return float(v)
        if isinstance(v, (complex, np.complexfloating)):
            return {"__complex__": [float(v.real), float(v.imag)]}
        if isinstance(v, np.ndarray):
            arr = np.ascontiguousarray(v)
            if arr.dtype.kind == "U":
                arr = arr.astype(f"<U{max(1, arr.dtype.itemsize // 4)}")
            elif arr.dtype.str not in DTYPES:
                native = arr.dtype.newbyteorder("<")
                if native.str not in DTYPES:
                    raise EncodeError(f"array dtype {arr.dtype} cannot be sent; allowed: {sorted(DTYPES)}")
                arr = arr.astype(native)
            buffers.append(arr)
            return {"__ndarray__": len(buffers) - 1}
        if isinstance(v, list):
            return [enc(x, depth + 1) for x in v]
        if isinstance(v, tuple):
            return {"__tuple__": [enc(x, depth + 1) for x in v]}
        if isinstance(v, dict):
            return {"__dict__": [[enc(k, depth + 1), enc(x, depth + 1)] for k, x in v.items()]}
        if isinstance(v, os.PathLike):
            return os.fspath(v)
        name = _class_name(type(v))
        if name in WIRE_CLASSES:
            names = WIRE_CLASSES[name]
            if names is None:
                names = tuple(f.name for f in dataclasses.fields(v) if f.init)
            return {"__object__": name, "fields": [[n, enc(getattr(v, n), depth + 1)] for n in names]}
        raise EncodeError(f"a {name} cannot be sent between processes; expected numbers, strings, "
                          f"arrays, lists, tuples, dicts or one of {sorted(WIRE_CLASSES)}")

    return enc(value, 0), buffers


def decode(body, buffers: list[np.ndarray]):
    """Inverse of :func:`encode`; raises ProtocolError on anything not produced by it.

    Parameters
    ----------
    body : object
        A frame's decoded JSON body.
    buffers : list of ndarray
        The frame's arrays, in order (as :func:`read_frame` returns them).

    Returns
    -------
    object
        The value; objects are rebuilt only for classes of :data:`WIRE_CLASSES`.
    """

    def dec(v, depth):
        if depth > MAX_DEPTH:
            raise ProtocolError(f"value nested deeper than {MAX_DEPTH} levels")
        if v is None or isinstance(v, (bool, int, float, str)):
            return v
        if isinstance(v, list):
            return [dec(x, depth + 1) for x in v]
        if not isinstance(v, dict) or len(v) not in (1, 2):
            raise ProtocolError(f"unexpected value of type {type(v).__name__} in a message")
        if "__ndarray__" in v and len(v) == 1:
            i = v["__ndarray__"]
            if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(buffers):
                raise ProtocolError(f"array reference {i!r} outside the {len(buffers)} buffers")
            return buffers[i]
        if "__tuple__" in v and len(v) == 1 and isinstance(v["__tuple__"], list):
            return tuple(dec(x, depth + 1) for x in v["__tuple__"])
        if "__dict__" in v and len(v) == 1 and isinstance(v["__dict__"], list):
            out = {}
            for pair in v["__dict__"]:
                if not isinstance(pair, list) or len(pair) != 2:
                    raise ProtocolError("a dict entry is not a [key, value] pair")
                key = dec(pair[0], depth + 1)
                try:
                    hash(key)
                except TypeError:
                    raise ProtocolError(f"unhashable dict key of type {type(key).__name__}") from None
                out[key] = dec(pair[1], depth + 1)
            return out
        if "__complex__" in v and len(v) == 1:
            pair = v["__complex__"]
            if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(p, (int, float)) for p in pair)):
                raise ProtocolError("a complex number is not [re, im]")
            return complex(pair[0], pair[1])
        if "__object__" in v and "fields" in v:
            return _construct(v["__object__"], v["fields"], dec, depth)
        raise ProtocolError(f"unknown tagged value with keys {sorted(v)[:4]}")

    return dec(body, 0)


def _construct(name, fields, dec, depth):
    if not isinstance(name, str) or name not in WIRE_CLASSES:
        shown = name if isinstance(name, str) else type(name).__name__
        raise ProtocolError(f"class {shown[:200]!r} is not one the protocol carries")
    module_name, _, qualname = name.rpartition(".")
    cls = getattr(importlib.import_module(module_name), qualname, None)
    if not isinstance(cls, type) or _class_name(cls) != name:
        raise ProtocolError(f"class {name!r} is not importable")
    if not isinstance(fields, list) or not all(isinstance(p, list) and len(p) == 2 and isinstance(p[0], str)
                                               for p in fields):
        raise ProtocolError(f"fields of {name!r} are not [name, value] pairs")
    allowed = WIRE_CLASSES[name]
    if allowed is None:
        allowed = tuple(f.name for f in dataclasses.fields(cls) if f.init)
    kwargs = {}
    for key, value in fields:
        if key not in allowed or key in kwargs:
            raise ProtocolError(f"field {key[:100]!r} is not a field of {name!r} or repeats")
        kwargs[key] = dec(value, depth + 1)
    try:
        return cls(**kwargs)
    except Exception as err:  # the class's own checks refused the values
        raise ProtocolError(f"{name} refused the values sent: {type(err).__name__}: {err}") from None


# --- frames on a socket ---------------------------------------------------------------------------
def write_frame(sock: socket.socket, kind: str, body=None, buffers=(), deadline: float | None = None) -> None:
    """Send one frame; ``deadline`` is a ``time.monotonic()`` value (None: block).

    Parameters
    ----------
    sock : socket.socket
        A connected stream socket.
    kind : str
        The message type, one of :data:`MESSAGE_TYPES`.
    body : object, optional
        JSON-able header body (an :func:`encode` body).
    buffers : sequence of ndarray, optional
        Arrays sent raw after the header, in order.
    deadline : float, optional
        ``time.monotonic()`` by which the whole frame must have been sent; None blocks.

    Raises
    ------
    EncodeError
        For an unknown message type or a header larger than ``MAX_HEADER_BYTES``.
    DeadlineError
        If the other end did not take the frame before ``deadline``.
    """
    if kind not in MESSAGE_TYPES:
        raise EncodeError(f"unknown message type {kind!r}")
    meta = [{"dtype": b.dtype.str, "shape": list(b.shape), "nbytes": int(b.nbytes)} for b in buffers]
    header = json.dumps({"type": kind, "body": body, "buffers": meta}, allow_nan=True,
                        separators=(",", ":")).encode()
    if len(header) > MAX_HEADER_BYTES:
        raise EncodeError(f"message header of {len(header)} bytes exceeds {MAX_HEADER_BYTES}")
    chunks = [_PREFIX.pack(MAGIC, len(header)), header] + [memoryview(b.reshape(-1).view(np.uint8)) for b in buffers]
    if deadline is None:
        sock.settimeout(None)
    for chunk in chunks:
        if deadline is not None:
            sock.settimeout(max(1e-3, deadline - time.monotonic()))
        try:
            sock.sendall(chunk)
        except TimeoutError:
            raise DeadlineError("the other end did not take the message before the deadline") from None
    sock.settimeout(None)


def _read_exact(sock: socket.socket, n: int, deadline: float, watch_fd: int | None) -> bytearray:
    out = bytearray(n)
    view = memoryview(out)
    got = 0
    while got < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise DeadlineError(f"no data for {n - got} of {n} bytes before the deadline")
        fds = [sock] if watch_fd is None else [sock, watch_fd]
        ready, _, _ = select.select(fds, [], [], min(remaining, 3600.0))
        if sock in ready:
            count = sock.recv_into(view[got:], n - got)
            if count == 0:
                raise PeerGone(f"the connection closed after {got} of {n} bytes")
            got += count
        elif watch_fd is not None and watch_fd in ready:
            # the process ended; data it wrote before ending is still readable, anything else not
            if not select.select([sock], [], [], 0)[0]:
                raise PeerGone(f"the process ended after {got} of {n} bytes")
    return out


def _check_buffer(meta, index: int) -> tuple[np.dtype, tuple[int, ...], int]:
    if not isinstance(meta, dict) or set(meta) != {"dtype", "shape", "nbytes"}:
        raise ProtocolError(f"buffer {index}: expected dtype, shape and nbytes")
    dtype, shape, nbytes = meta["dtype"], meta["shape"], meta["nbytes"]
    if not isinstance(dtype, str):
        raise ProtocolError(f"buffer {index}: dtype is not a string")
    if dtype not in DTYPES:
        chars = dtype[2:]
        if not (dtype.startswith("<U") and chars.isdigit() and 0 < int(chars) <= MAX_UNICODE_CHARS):
            raise ProtocolError(f"buffer {index}: dtype {dtype[:40]!r} is not allowed; allowed: {sorted(DTYPES)} "
                                f"and <U1..<U{MAX_UNICODE_CHARS}")
    if (not isinstance(shape, list) or len(shape) > MAX_NDIM
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
        raise ProtocolError(f"buffer {index}: shape must be a list of at most {MAX_NDIM} non-negative integers")
    dt = np.dtype(dtype)
    if isinstance(nbytes, bool) or not isinstance(nbytes, int) or nbytes != math.prod(shape) * dt.itemsize:
        raise ProtocolError(f"buffer {index}: {nbytes!r} bytes do not match shape {shape} of {dtype}")
    return dt, tuple(shape), nbytes


def read_frame(sock: socket.socket, deadline: float, max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
               watch_fd: int | None = None, expect=MESSAGE_TYPES) -> tuple[str, object, list[np.ndarray]]:
    """Read and check one frame; returns ``(type, body, arrays)`` with the body not yet decoded.

    Parameters
    ----------
    sock : socket.socket
        A connected stream socket.
    deadline : float
        ``time.monotonic()`` by which the whole frame must have arrived.
    max_bytes : int
        Limit of header plus buffers, in bytes; checked before any buffer is read.
    watch_fd : int, optional
        A pidfd (or any fd that becomes readable when the peer process ends): a read stops at
        once when it ends, even if another process still holds the connection open.
    expect : set of str
        Message types accepted here.

    Raises
    ------
    DeadlineError
        If the frame did not arrive whole before ``deadline``.
    PeerGone
        If the connection closed, or the watched process ended, before a whole frame.
    ProtocolError
        For a bad magic, header, message type, buffer description or a size over ``max_bytes``.
    """
    prefix = bytes(_read_exact(sock, _PREFIX.size, deadline, watch_fd))
    magic, header_len = _PREFIX.unpack(prefix)
    if magic != MAGIC:
        raise ProtocolError(f"frame starts with {prefix[:4]!r}, not {MAGIC!r}")
    if header_len > min(MAX_HEADER_BYTES, max_bytes):
        raise ProtocolError(f"frame header announces {header_len} bytes, more than {min(MAX_HEADER_BYTES, max_bytes)}")
    raw = _read_exact(sock, header_len, deadline, watch_fd)
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise ProtocolError(f"frame header is not JSON: {type(err).__name__}: {str(err)[:200]}") from None
    if not isinstance(header, dict) or set(header) != {"type", "body", "buffers"}:
        raise ProtocolError("frame header must hold exactly type, body and buffers")
    kind = header["type"]
    if kind not in expect:
        shown = kind[:40] if isinstance(kind, str) else type(kind).__name__
        raise ProtocolError(f"message type {shown!r} is not one of {sorted(expect)}")
    metas = header["buffers"]
    if not isinstance(metas, list) or len(metas) > MAX_BUFFERS:
        raise ProtocolError(f"buffers must be a list of at most {MAX_BUFFERS}")
    checked = [_check_buffer(m, i) for i, m in enumerate(metas)]
    total = header_len + sum(c[2] for c in checked)
    if total > max_bytes:
        raise ProtocolError(f"message of {total} bytes exceeds the limit of {max_bytes} bytes")
    arrays = []
    for dt, shape, nbytes in checked:
        data = _read_exact(sock, nbytes, deadline, watch_fd)
        arrays.append(np.frombuffer(data, dtype=dt).reshape(shape))
    return kind, header["body"], arrays
