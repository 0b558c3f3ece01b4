"""The data-only protocol between the caller and an FMU worker (casapeak/fmu/wire.py).

Known answers: what goes in must come out equal (arrays bit for bit, with dtype and shape), and
every frame that breaks a rule of the protocol is refused with ProtocolError before anything
of it is used; nothing is ever unpickled.
"""

import json
import socket
import struct
import time

import numpy as np
import pytest

from casapeak.fmu import wire
from casapeak.fmu.linearise import LinearModel
from casapeak.frd import FRD


def _pair():
    a, b = socket.socketpair()
    return a, b


def _round_trip(value, kind="ok"):
    a, b = _pair()
    with a, b:
        body, buffers = wire.encode(value)
        wire.write_frame(a, kind, body, buffers, deadline=time.monotonic() + 5)
        got_kind, got_body, arrays = wire.read_frame(b, time.monotonic() + 5)
    assert got_kind == kind
    return wire.decode(got_body, arrays)


def test_values_arrays_and_allowlisted_classes_round_trip():
    A = np.arange(12.0).reshape(3, 4)
    value = {"a": [1, 2.5, None, True, "x\u202e"], (1, "k"): (np.float32(2), np.int64(7)), 3: 1 + 2j,
             "arrays": [A, np.array([True, False]), np.array(["F_x", "theta_z"]), np.zeros((0, 3), dtype="<i4"),
                        A.T, np.arange(3, dtype=">f8"), np.array([1 + 1j, np.nan])], "nan": float("nan")}
    out = _round_trip(value)
    assert out["a"] == value["a"] and out[(1, "k")] == (2.0, 7) and out[3] == 1 + 2j
    for got, want in zip(out["arrays"], value["arrays"]):
        np.testing.assert_array_equal(got, want)
        assert got.shape == want.shape and got.dtype.kind == want.dtype.kind
    assert np.isnan(out["nan"])
    lin = LinearModel(A=np.eye(2), B=np.ones((2, 1)), C=np.ones((1, 2)), D=np.zeros((1, 1)), states=("x", "v"),
                      inputs=("F",), outputs=("x",), method="directional", crosscheck={"max_rel": 1e-12},
                      metadata={"fmu_sha256": "ab"})
    omega = np.array([1.0, 2.0, 4.0])
    frd = FRD(omega, 1 / (1j * omega), ["F"], ["x"], {"source": "test"})
    got_lin, got_frd = _round_trip([lin, frd])
    assert isinstance(got_lin, LinearModel) and got_lin.states == ("x", "v") and got_lin.metadata == lin.metadata
    np.testing.assert_array_equal(got_lin.B, lin.B)
    assert isinstance(got_frd, FRD) and got_frd.inputs == frd.inputs
    np.testing.assert_array_equal(got_frd.response, frd.response)


def test_a_value_outside_the_protocol_cannot_be_sent():
    class Local:
        pass

    with pytest.raises(wire.EncodeError, match="cannot be sent"):
        wire.encode({"x": Local()})
    with pytest.raises(wire.EncodeError, match="dtype object"):
        wire.encode(np.array([object()]))


def _raw_frame(header: dict, tail: bytes = b"") -> bytes:
    data = json.dumps(header).encode()
    return b"CPK1" + struct.pack(">I", len(data)) + data + tail


def _read_raw(raw: bytes, max_bytes=wire.DEFAULT_MAX_MESSAGE_BYTES, timeout_s=2.0):
    a, b = _pair()
    with a, b:
        a.sendall(raw)
        kind, body, arrays = wire.read_frame(b, time.monotonic() + timeout_s, max_bytes)
        return wire.decode(body, arrays)


BAD_FRAMES = {
    "pickle": (struct.pack("!i", 5) + b"\x80\x04N.", "not b'CPK1'"),
    "type": (_raw_frame({"type": "exec", "body": None, "buffers": []}), "message type 'exec'"),
    "keys": (_raw_frame({"type": "ok", "body": None, "buffers": [], "code": 1}), "exactly type, body and buffers"),
    "json": (b"CPK1" + struct.pack(">I", 3) + b"{x}", "not JSON"),
    "deep_json": (b"CPK1" + struct.pack(">I", 200002) + b"[" * 100001 + b"]" * 100001, "not JSON"),
    "dtype": (_raw_frame({"type": "ok", "body": None, "buffers": [{"dtype": "|O", "shape": [1], "nbytes": 8}]},
                         b"\0" * 8), "dtype '|O' is not allowed"),
    "shape": (_raw_frame({"type": "ok", "body": None, "buffers": [{"dtype": "<f8", "shape": [3], "nbytes": 8}]},
                         b"\0" * 8), "do not match shape"),
    "class": (_raw_frame({"type": "ok", "body": {"__object__": "os.system", "fields": [["command", "true"]]},
                          "buffers": []}), "'os.system' is not one the protocol carries"),
    "field": (_raw_frame({"type": "ok", "body": {"__object__": "casapeak.frd.FRD", "fields": [["__class__", 1]]},
                          "buffers": []}), "is not a field of"),
    "reference": (_raw_frame({"type": "ok", "body": {"__ndarray__": 3}, "buffers": []}), "outside the 0 buffers"),
    "tag": (_raw_frame({"type": "ok", "body": {"__reduce__": 1}, "buffers": []}), "unknown tagged value"),
    "nesting": (_raw_frame({"type": "ok", "body": json.loads("[" * 100 + "]" * 100), "buffers": []}),
                "nested deeper"),
    "key": (_raw_frame({"type": "ok", "body": {"__dict__": [[[1], 2]]}, "buffers": []}), "unhashable dict key"),
}


@pytest.mark.parametrize("name", sorted(BAD_FRAMES))
def test_a_frame_that_breaks_the_protocol_is_refused(name):
    raw, words = BAD_FRAMES[name]
    with pytest.raises(wire.ProtocolError, match=words.replace("(", "\\(").replace("|", "\\|")):
        _read_raw(raw)


def test_the_size_limit_applies_before_any_buffer_is_read():
    header = {"type": "ok", "body": None, "buffers": [{"dtype": "|u1", "shape": [1 << 30], "nbytes": 1 << 30}]}
    # the frame holds the header only: a reader that went on to read the 1 GiB buffer would wait out
    # _read_raw's deadline (DeadlineError), so this error says it refused from the header
    with pytest.raises(wire.ProtocolError, match="exceeds the limit of 1048576 bytes"):
        _read_raw(_raw_frame(header), max_bytes=1 << 20)


@pytest.mark.parametrize("raw", [b"CP", b"CPK1" + struct.pack(">I", 1 << 20), _raw_frame(
    {"type": "ok", "body": None, "buffers": [{"dtype": "<f8", "shape": [4], "nbytes": 32}]}, b"\0" * 8)],
    ids=["prefix", "header", "buffer"])
def test_a_stalled_frame_ends_at_its_deadline(raw):
    t0 = time.perf_counter()
    with pytest.raises(wire.DeadlineError):
        _read_raw(raw, timeout_s=0.3)
    assert 0.3 <= time.perf_counter() - t0 < 2.0


def test_a_closed_connection_is_peer_gone():
    a, b = _pair()
    with b:
        a.sendall(b"CPK1")
        a.close()
        with pytest.raises(wire.PeerGone):
            wire.read_frame(b, time.monotonic() + 2)


def test_the_seccomp_filter_assembles_for_each_architecture():
    from casapeak.fmu.sandbox import seccomp_program

    for machine in ("x86_64", "aarch64"):
        code = seccomp_program(machine)
        assert len(code) % 8 == 0 and 20 < len(code) // 8 < 256
