"""The closed-loop sample loop in C: one ctypes crossing per chunk instead of ~10 per sample.

:class:`casapeak.scan.simulate.ClosedLoopSimulator` runs its sample loop in C where it applies, with
the Python loop over ctypes as its fall-back (:data:`casapeak.scan.simulate.ENGINES`). This module
is the ``'c'`` engine: the loop of the
module docstring of :mod:`casapeak.scan.simulate` (set states, read outputs, ``e = r - n - y``,
``[x_c+; u] = M_c [x_c; e]``, command into the delay line, inputs set, ``substeps`` classical
RK4 steps), written once in C (:data:`C_SOURCE`) and called once per chunk of samples with the
FMU's own function pointers, the same ones the baseline calls through ctypes. The FMU sees the
same calls with the same arguments in the same order; only the sums differ in rounding (the
controller product over the nonzeros of the block-diagonal ``M_c`` in row order, the RK4 sums
left to right, against numpy's BLAS products), which stays at a few ulps of the signals in a
stable loop (``tests/test_fast_loop.py`` states and checks the tolerance).

The library is compiled by the system C compiler (``$CC``, else ``cc``) on first use into a
cache folder (:func:`casapeak.cache.cache_dir`), named by the hash of the source,
and reused. An isolated FMU worker may not start a compiler (its seccomp filter forbids
``execve``), so :func:`casapeak.study.context.fmu_work` builds it in the parent first; where it cannot
be built or loaded, :func:`library` says why and the simulator runs the ctypes baseline.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from casapeak.cache import cache_dir

__all__ = ["C_SOURCE", "CSampleLoop", "c_loop_unavailable", "library"]

log = logging.getLogger(__name__)

C_SOURCE = r"""
#include <stddef.h>

typedef int (*set_states_t)(void *, const double *, size_t);
typedef int (*get_der_t)(void *, double *, size_t);
typedef int (*set_time_t)(void *, double);
typedef int (*get_real2_t)(void *, const unsigned int *, size_t, double *);
typedef int (*get_real3_t)(void *, const unsigned int *, size_t, double *, size_t);
typedef int (*set_real2_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*set_real3_t)(void *, const unsigned int *, size_t, const double *, size_t);

typedef struct {
    void *inst;
    void *set_states, *get_der, *set_time, *get_real, *set_real;
    long fmi3, time_dependent, nx, na, nu, nc, substeps, d;
    const unsigned int *vr_out, *vr_in;
    double h;
    const long *m_ptr, *m_idx;    /* M_c in compressed rows: (nc + na) rows */
    const double *m_val;
    double *V, *Z;                /* [x_c; e], [x_c+; u] */
    double *S;                    /* rows x, k1, k2, k3, k4 (5 nx) */
    double *XT;
    const double *RN, *FF;        /* n x na: reference - noise, feedforward */
    double *U;                    /* (n + d) x nu: held inputs; the command of k lands in row k + d */
    double *Y;                    /* n x na: outputs */
} loop_t;

static int get_y(const loop_t *L, double *y) {
    if (L->fmi3)
        return ((get_real3_t)L->get_real)(L->inst, L->vr_out, (size_t)L->na, y, (size_t)L->na);
    return ((get_real2_t)L->get_real)(L->inst, L->vr_out, (size_t)L->na, y);
}

static int set_u(const loop_t *L, const double *u) {
    if (L->fmi3)
        return ((set_real3_t)L->set_real)(L->inst, L->vr_in, (size_t)L->nu, u, (size_t)L->nu);
    return ((set_real2_t)L->set_real)(L->inst, L->vr_in, (size_t)L->nu, u);
}

/* Samples k0 .. k1 - 1; returns the worst FMI status (> 1: stopped at *at). */
int casapeak_sample_loop(const loop_t *L, long k0, long k1, long *at) {
    set_states_t set_states = (set_states_t)L->set_states;
    get_der_t get_der = (get_der_t)L->get_der;
    set_time_t set_time = (set_time_t)L->set_time;
    const size_t nx = (size_t)L->nx;
    const long na = L->na, nc = L->nc, nu = L->nu, nrow = L->nc + L->na;
    double *X = L->S, *K1 = L->S + nx, *K2 = L->S + 2 * nx, *K3 = L->S + 3 * nx, *K4 = L->S + 4 * nx;
    const double hs = L->h / (double)L->substeps;
    int st = 0;
    for (long k = k0; k < k1; ++k) {
        double *y = L->Y + k * na;
        st |= set_states(L->inst, X, nx);
        st |= get_y(L, y);
        for (long i = 0; i < na; ++i)
            L->V[nc + i] = L->RN[k * na + i] - y[i];
        for (long r = 0; r < nrow; ++r) {
            double acc = 0.0;
            for (long p = L->m_ptr[r]; p < L->m_ptr[r + 1]; ++p)
                acc += L->m_val[p] * L->V[L->m_idx[p]];
            L->Z[r] = acc;
        }
        for (long i = 0; i < nc; ++i)
            L->V[i] = L->Z[i];
        double *cmd = L->U + (k + L->d) * nu;
        for (long i = 0; i < na; ++i)
            cmd[i] = L->Z[nc + i] + L->FF[k * na + i];
        st |= set_u(L, L->U + k * nu);
        const double t = (double)k * L->h;
        for (long j = 0; j < L->substeps; ++j) {
            if (j)
                st |= set_states(L->inst, X, nx);
            const double ts = t + (double)j * hs;
            /* a time-invariant model gets its time once per step, a time-dependent one per stage */
            st |= set_time(L->inst, ts);
            st |= get_der(L->inst, K1, nx);
            for (size_t i = 0; i < nx; ++i) L->XT[i] = X[i] + (hs / 2) * K1[i];
            if (L->time_dependent) st |= set_time(L->inst, ts + hs / 2);
            st |= set_states(L->inst, L->XT, nx);
            st |= get_der(L->inst, K2, nx);
            for (size_t i = 0; i < nx; ++i) L->XT[i] = X[i] + (hs / 2) * K2[i];
            st |= set_states(L->inst, L->XT, nx);
            st |= get_der(L->inst, K3, nx);
            for (size_t i = 0; i < nx; ++i) L->XT[i] = X[i] + hs * K3[i];
            if (L->time_dependent) st |= set_time(L->inst, ts + hs);
            st |= set_states(L->inst, L->XT, nx);
            st |= get_der(L->inst, K4, nx);
            for (size_t i = 0; i < nx; ++i)
                X[i] = X[i] + (hs / 6) * K1[i] + (hs / 3) * K2[i] + (hs / 3) * K3[i] + (hs / 6) * K4[i];
        }
        if (st > 1) {
            *at = k;
            return st;
        }
    }
    return st;
}
"""

_long_p = ctypes.POINTER(ctypes.c_long)
_double_p = ctypes.POINTER(ctypes.c_double)
_uint_p = ctypes.POINTER(ctypes.c_uint)


class _Loop(ctypes.Structure):
    _fields_ = ([("inst", ctypes.c_void_p)]
                + [(n, ctypes.c_void_p) for n in ("set_states", "get_der", "set_time", "get_real", "set_real")]
                + [(n, ctypes.c_long) for n in ("fmi3", "time_dependent", "nx", "na", "nu", "nc", "substeps", "d")]
                + [("vr_out", _uint_p), ("vr_in", _uint_p), ("h", ctypes.c_double),
                   ("m_ptr", _long_p), ("m_idx", _long_p), ("m_val", _double_p)]
                + [(n, _double_p) for n in ("V", "Z", "S", "XT", "RN", "FF", "U", "Y")])


_LIBRARY: dict[str, object] = {}


def library():
    """``(ctypes library, None)`` or ``(None, reason)``: the compiled loop, built on first use."""
    if "lib" in _LIBRARY:
        return _LIBRARY["lib"], _LIBRARY["reason"]
    lib, reason = None, None
    digest = hashlib.sha256(C_SOURCE.encode()).hexdigest()[:16]
    target = cache_dir() / f"sample_loop_{digest}.so"
    try:
        if not target.is_file():
            _compile(target)
            log.info("compiled the C sample loop into %s", target)
        lib = ctypes.CDLL(str(target))
        lib.casapeak_sample_loop.restype = ctypes.c_int
        lib.casapeak_sample_loop.argtypes = [ctypes.POINTER(_Loop), ctypes.c_long, ctypes.c_long, _long_p]
    except (OSError, subprocess.SubprocessError, RuntimeError) as err:
        lib, reason = None, f"the C sample loop could not be built or loaded ({err})"
        log.info("%s", reason)
    _LIBRARY.update(lib=lib, reason=reason)
    return lib, reason


def _compile(target: Path) -> None:
    cc = os.environ.get("CC") or "cc"
    if shutil.which(cc) is None:
        raise RuntimeError(f"no C compiler {cc!r} on PATH")
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp) / "sample_loop.c"
        src.write_text(C_SOURCE)
        out = Path(tmp) / target.name
        # no fused multiply-adds and no reassociation: the sums round as written
        cmd = [cc, "-O2", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math", "-o", str(out), str(src)]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {done.stderr.strip()[:400]}")
        os.replace(out, target)   # atomic: a concurrent build or reader sees a whole library or none


def c_loop_unavailable(plant) -> str | None:
    """Why the C engine cannot run this plant, or None when it can.

    Parameters
    ----------
    plant : SimulationPlant
        The plant instance of the scan.

    Returns
    -------
    str or None
        The reason (a Co-Simulation FMU, one that needs ``CompletedIntegratorStep``, or a C loop
        that could not be built or loaded), or None.
    """
    if plant.kind != "ModelExchange":
        return f"{plant.kind} FMU: the C sample loop integrates a Model Exchange FMU's derivatives"
    if plant.needs_completed_integrator_step:
        return "the FMU needs CompletedIntegratorStep after every step; the ctypes loop handles its event requests"
    return library()[1]


def _ptr(a: np.ndarray, kind):
    return a.ctypes.data_as(kind)


class CSampleLoop:
    """The C loop bound to one run's arrays (all kept alive here while it runs).

    Parameters
    ----------
    plant : SimulationPlant
        Model Exchange, with :func:`c_loop_unavailable` None.
    out_vrs, in_vrs : sequences of int
        Value references of the outputs and of the held inputs (actuators then exogenous).
    h : float
        Sample period, s.
    substeps : int
    Mc : (nc + na, nc + na) ndarray
    RN, FF : (n, na) C-contiguous, reference minus noise and feedforward
    U : (n + d, nu) C-contiguous, input rows (written: the commands)
    Y : (n, na) C-contiguous (written: the outputs)
    d : int
        Delay, samples.
    x0 : (nx,) initial states
    """

    def __init__(self, plant, out_vrs, in_vrs, h, substeps, Mc, RN, FF, U, Y, d, x0):
        lib, reason = library()
        if lib is None:
            raise RuntimeError(reason)
        self._fn = lib.casapeak_sample_loop
        self.plant = plant
        na, nu, nx = len(out_vrs), len(in_vrs), plant.nx
        nc = Mc.shape[0] - na
        rows = [np.nonzero(Mc[r])[0] for r in range(Mc.shape[0])]
        self._keep = {
            "vr_out": np.array(out_vrs, dtype=np.uintc), "vr_in": np.array(in_vrs, dtype=np.uintc),
            "m_ptr": np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int_),
            "m_idx": (np.concatenate(rows) if rows else np.zeros(0)).astype(np.int_),
            "m_val": np.ascontiguousarray(np.concatenate([Mc[r, idx] for r, idx in enumerate(rows)]) if rows
                                          else np.zeros(0)),
            "V": np.zeros(nc + na), "Z": np.zeros(nc + na), "S": np.zeros((5, nx)), "XT": np.zeros(nx),
            "RN": RN, "FF": FF, "U": U, "Y": Y,
        }
        self._keep["S"][0] = x0
        for name in ("RN", "FF", "U", "Y"):
            a = self._keep[name]
            if not (a.flags.c_contiguous and a.dtype == np.float64):
                raise ValueError(f"{name} must be a C-contiguous float64 array")
        k = self._keep
        fp = {name: ctypes.cast(getattr(plant, attr), ctypes.c_void_p).value
              for name, attr in (("set_states", "set_states"), ("get_der", "get_derivatives"),
                                 ("set_time", "set_time"), ("get_real", "get_real"), ("set_real", "set_real"))}
        self._loop = _Loop(inst=plant.component.value if hasattr(plant.component, "value") else plant.component,
                           fmi3=int(plant.fmi_version.startswith("3")), time_dependent=int(plant.time_dependent),
                           nx=nx, na=na, nu=nu, nc=nc, substeps=int(substeps), d=int(d),
                           vr_out=_ptr(k["vr_out"], _uint_p), vr_in=_ptr(k["vr_in"], _uint_p), h=float(h),
                           m_ptr=_ptr(k["m_ptr"], _long_p), m_idx=_ptr(k["m_idx"], _long_p),
                           m_val=_ptr(k["m_val"], _double_p),
                           **{n: _ptr(k[n], _double_p) for n in ("V", "Z", "S", "XT", "RN", "FF", "U", "Y")},
                           **fp)
        self._at = ctypes.c_long(-1)

    def __call__(self, k0: int, k1: int) -> None:
        """Run samples ``k0 .. k1 - 1``; an FMI status above warning raises FMUCallError."""
        st = self._fn(ctypes.byref(self._loop), k0, k1, ctypes.byref(self._at))
        if st > 1:
            self.plant.check(st, f"the C sample loop at t = {self._at.value * self._loop.h:.6g} s "
                                 f"(SetContinuousStates/GetReal/SetReal/SetTime/GetDerivatives)", ())
