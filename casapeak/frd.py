"""Frequency response data (FRD): the one data type the design works on.

Layout follows python-control's ``FRD``: ``omega`` in rad/s, strictly increasing and positive,
``response`` complex with shape ``(n_out, n_in, n_freq)``, inputs and outputs named.
All algebra is per frequency and vectorised over the frequency axis (no Python loop over
frequencies): series product ``a @ b``, sums, per-frequency inverse, sensitivity. ``*`` is
only scalar times FRD (python-control's ``*`` of two systems is ``@`` here); the element-wise
product is :meth:`FRD.elementwise`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.atomic import atomic_save_npz
from casapeak.strict_json import to_jsonable
from casapeak.exceptions import DataError, DimensionError, GridError

__all__ = ["FRD_FILE_VERSION", "paper_grid_rad_s", "check_grid", "FRD"]

#: Format version written by :meth:`FRD.save`; bump when the file layout changes.
FRD_FILE_VERSION = 1


def paper_grid_rad_s(n: int = 1000, f_min_hz: float = 1.0, f_max_hz: float = 500.0) -> np.ndarray:
    """The paper's design grid: ``n`` log-spaced points from ``f_min_hz`` to ``f_max_hz``, in rad/s.

    Paper section 4: 1000 points, 1 Hz to 500 Hz.

    Parameters
    ----------
    n : int
        Number of points.
    f_min_hz, f_max_hz : float
        Ends of the grid, Hz.
    """
    if n < 2 or not (0 < f_min_hz < f_max_hz) or not np.isfinite(f_max_hz):
        raise GridError(f"a grid needs n >= 2 and 0 < f_min_hz < f_max_hz; got n={n}, "
                        f"f_min_hz={f_min_hz}, f_max_hz={f_max_hz}")
    return 2 * np.pi * np.logspace(np.log10(f_min_hz), np.log10(f_max_hz), int(n))


def check_grid(omega: Any) -> np.ndarray:
    """Return ``omega`` as a float array after checking it is a valid frequency grid (rad/s).

    Parameters
    ----------
    omega : array_like (n_freq,)
        Frequencies, rad/s: positive, finite, strictly increasing.
    """
    try:
        w = np.asarray(omega, dtype=float)
    except (TypeError, ValueError) as err:
        raise GridError(f"frequency grid must be real numbers in rad/s; got {omega!r:.80}") from err
    if w.ndim != 1 or w.size < 1:
        raise GridError(f"frequency grid must be a non-empty 1-D array in rad/s; got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise GridError(f"frequency grid has {int(np.sum(~np.isfinite(w)))} NaN/inf values; expected finite rad/s")
    if np.any(w <= 0):
        raise GridError(f"frequency grid must be positive (rad/s); smallest value is {w.min():g}")
    steps = np.diff(w)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise GridError("frequency grid must be strictly increasing; "
                        f"omega[{k}] = {w[k]:g} is followed by omega[{k + 1}] = {w[k + 1]:g} rad/s")
    return w


def _names(names: Sequence[str] | None, n: int, prefix: str, what: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{prefix}[{i}]" for i in range(n))
    names = tuple(str(x) for x in ([names] if isinstance(names, str) else names))
    if len(names) != n:
        raise DimensionError(f"{what} names: expected {n}, got {len(names)} ({list(names)})")
    if len(set(names)) != n:
        raise DimensionError(f"{what} names must be unique; got {list(names)}")
    return names


class FRD:
    """Frequency response data of a MIMO system.

    Parameters
    ----------
    omega : 1D array_like
        Frequencies in rad/s, strictly increasing and positive.
    response : array_like, complex
        Shape ``(n_out, n_in, n_freq)``; a 1-D array is taken as SISO.
    inputs, outputs : sequence of str, optional
        Names; default ``u[i]`` and ``y[i]`` as in python-control.
    metadata : dict, optional
        Provenance (source FMU hash, operating point, parameters, ...); must be JSON-serialisable to save.
    """

    __array_priority__ = 1000  # so that ndarray * FRD defers to FRD.__rmul__

    def __init__(self, omega, response, inputs=None, outputs=None, metadata=None):
        self.omega = check_grid(omega)
        r = np.asarray(response, dtype=complex)
        if r.ndim == 1:
            r = r[None, None, :]
        if r.ndim != 3 or r.shape[2] != self.omega.size:
            raise DimensionError(f"response must have shape (n_out, n_in, n_freq={self.omega.size}); got {r.shape}")
        bad = ~np.isfinite(r)
        if bad.any():
            i, j, k = (int(v[0]) for v in np.nonzero(bad))
            raise DataError(f"response has {int(bad.sum())} NaN/inf values; first at element ({i}, {j}), "
                            f"{self.omega[k] / (2 * np.pi):.4g} Hz; expected finite complex values")
        self.response = r
        self.outputs = _names(outputs, r.shape[0], "y", "output")
        self.inputs = _names(inputs, r.shape[1], "u", "input")
        self.metadata = dict(metadata or {})

    # --- construction -----------------------------------------------------------------------
    @classmethod
    def from_siso(cls, omega, h, input: str = "u", output: str = "y", metadata=None) -> FRD:
        """A 1x1 FRD from a complex response ``h`` of shape ``(n_freq,)``."""
        return cls(omega, np.asarray(h, dtype=complex)[None, None, :], (input,), (output,), metadata)

    @classmethod
    def diagonal(cls, omega, responses, inputs=None, outputs=None, metadata=None) -> FRD:
        """A square diagonal FRD from SISO responses (e.g. the decentralised controllers)."""
        h = np.asarray(responses, dtype=complex)
        if h.ndim != 2:
            raise DimensionError(f"diagonal() expects responses of shape (n, n_freq); got {h.shape}")
        n = h.shape[0]
        r = np.zeros((n, n, h.shape[1]), dtype=complex)
        r[np.arange(n), np.arange(n), :] = h
        return cls(omega, r, inputs, outputs, metadata)

    @classmethod
    def identity(cls, omega, names: Sequence[str]) -> FRD:
        n = len(names)
        return cls.diagonal(omega, np.ones((n, len(omega))), names, names)

    @classmethod
    def from_state_space(cls, A, B, C, D, omega, inputs=None, outputs=None,
                         input_delay_s=0.0, output_delay_s=0.0, metadata=None) -> FRD:
        """Evaluate ``C (jw I - A)^-1 B + D`` on ``omega``, vectorised.

        Uses the modal form ``A = V diag(lambda) V^-1`` with one step of iterative refinement
        (no solve per frequency; see ``_ss_response``) and batched solves for near-defective A.
        ``input_delay_s`` / ``output_delay_s`` (scalar or one per input/output) multiply by
        ``exp(-jw tau)``.
        """
        w = check_grid(omega)
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, C, D))
        n = A.shape[0]
        if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or D.shape != (C.shape[0], B.shape[1]):
            raise DimensionError("state-space shapes do not fit: A (n, n), B (n, m), C (p, n), D (p, m); "
                                 f"got A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}")
        for name, m in zip("ABCD", (A, B, C, D)):
            if not np.all(np.isfinite(m)):
                raise DataError(f"state-space matrix {name} has NaN/inf entries")
        tau_in = _delays(input_delay_s, B.shape[1], "input_delay_s")
        tau_out = _delays(output_delay_s, C.shape[0], "output_delay_s")
        common = _common_delay(tau_in, tau_out)
        if common is not None:
            # One delay for every element: fold exp(-jw tau) into the modal basis, which is
            # smaller than the response (n + pairs rows against n_out * n_in).
            resp = _ss_response(A, B, C, D, 1j * w, _phasor(common, w) if common else None)
        else:
            resp = _ss_response(A, B, C, D, 1j * w)
            resp *= _phasor(tau_in, w)[None, :, :]
            resp *= _phasor(tau_out, w)[:, None, :]
        return cls(w, resp, inputs, outputs, metadata)

    @classmethod
    def from_control(cls, sys, metadata=None) -> FRD:
        """From a python-control ``FRD`` (or any LTI system, evaluated on its own omega)."""
        omega = np.asarray(sys.omega, dtype=float)
        data = np.asarray(sys.frdata if hasattr(sys, "frdata") else sys(1j * omega), dtype=complex)
        if data.ndim == 1:
            data = data[None, None, :]
        return cls(omega, data, list(sys.input_labels), list(sys.output_labels), metadata)

    def to_control(self):
        """As a python-control ``FRD`` with the same names."""
        import control

        return control.FRD(self.response, self.omega, inputs=list(self.inputs), outputs=list(self.outputs))

    # --- access ----------------------------------------------------------------------------
    @property
    def freq_hz(self) -> np.ndarray:
        return self.omega / (2 * np.pi)

    @property
    def shape(self) -> tuple[int, int]:
        return self.response.shape[:2]

    @property
    def n_freq(self) -> int:
        return self.omega.size

    def _index(self, key, names: tuple[str, ...], what: str) -> int:
        if isinstance(key, (int, np.integer)):
            if not -len(names) <= key < len(names):
                raise DimensionError(f"{what} index {key} out of range for {len(names)} {what}s")
            return int(key) % len(names)
        if key in names:
            return names.index(key)
        import difflib

        close = difflib.get_close_matches(str(key), names, n=3)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise DimensionError(f"no {what} named {key!r}{hint}; {what}s are {list(names)}")

    def __getitem__(self, key) -> np.ndarray:
        """``frd[i, j]``: the complex response of output i to input j (int or name)."""
        if not (isinstance(key, tuple) and len(key) == 2):
            raise DimensionError("index an FRD as frd[output, input]")
        i = self._index(key[0], self.outputs, "output")
        j = self._index(key[1], self.inputs, "input")
        return self.response[i, j, :]

    def select(self, outputs=None, inputs=None) -> FRD:
        """A sub-system with the given outputs and inputs (names or indices), in that order.

        Parameters
        ----------
        outputs, inputs : sequence of str or int
            The outputs and inputs kept, by name or index.
        """
        oi = [self._index(k, self.outputs, "output") for k in (outputs if outputs is not None else self.outputs)]
        ii = [self._index(k, self.inputs, "input") for k in (inputs if inputs is not None else self.inputs)]
        return FRD(self.omega, self.response[np.ix_(oi, ii)], [self.inputs[k] for k in ii],
                   [self.outputs[k] for k in oi], self.metadata)

    def diagonal_elements(self) -> np.ndarray:
        """The diagonal ``(n, n_freq)`` of a square FRD."""
        self._require_square("diagonal_elements")
        n = self.shape[0]
        return self.response[np.arange(n), np.arange(n), :]

    def magnitude_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.response))

    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.response), axis=-1))

    # --- algebra ---------------------------------------------------------------------------
    def _check_grid_match(self, other: FRD, op: str) -> None:
        if other.omega.shape != self.omega.shape or not np.allclose(other.omega, self.omega, rtol=1e-12, atol=0):
            raise GridError(f"{op}: both FRDs must be on the same grid; got {self.n_freq} points "
                            f"[{self.freq_hz[0]:.4g}..{self.freq_hz[-1]:.4g} Hz] and {other.n_freq} points "
                            f"[{other.freq_hz[0]:.4g}..{other.freq_hz[-1]:.4g} Hz]")

    def _require_square(self, op: str) -> None:
        if self.shape[0] != self.shape[1]:
            raise DimensionError(f"{op} needs a square FRD; got {self.shape[0]}x{self.shape[1]}")

    def __matmul__(self, other: FRD) -> FRD:
        """Series connection ``self(jw) @ other(jw)``: other's outputs feed self's inputs."""
        if not isinstance(other, FRD):
            return NotImplemented
        self._check_grid_match(other, "a @ b")
        if self.shape[1] != other.shape[0]:
            raise DimensionError(f"a @ b: a has {self.shape[1]} inputs but b has {other.shape[0]} outputs")
        r = np.einsum("ijk,jlk->ilk", self.response, other.response)
        return FRD(self.omega, r, other.inputs, self.outputs)

    def _elementwise(self, other, op, symbol: str) -> FRD:
        if isinstance(other, FRD):
            self._check_grid_match(other, f"a {symbol} b")
            if other.shape != self.shape:
                raise DimensionError(f"a {symbol} b: shapes {self.shape} and {other.shape} differ")
            return FRD(self.omega, op(self.response, other.response), self.inputs, self.outputs)
        if np.isscalar(other):
            return FRD(self.omega, op(self.response, other), self.inputs, self.outputs)
        return NotImplemented

    def __add__(self, other):
        return self._elementwise(other, np.add, "+")

    __radd__ = __add__

    def __sub__(self, other):
        return self._elementwise(other, np.subtract, "-")

    def __rsub__(self, other):
        return (-1.0 * self).__add__(other)

    def __mul__(self, other):
        """Scalar times FRD. Two FRDs do not multiply with ``*``: python-control's ``*`` is the
        series connection, which here is ``a @ b``; the element-wise product is
        :meth:`elementwise`. Raises DimensionError for two FRDs, saying so."""
        if isinstance(other, FRD):
            raise DimensionError("a * b of two FRDs is ambiguous: write a @ b for the series connection "
                                 "(python-control's *) or a.elementwise(b) for the element-wise product")
        return self._elementwise(other, np.multiply, "*")

    __rmul__ = __mul__

    def elementwise(self, other: FRD) -> FRD:
        """Element-wise product ``self[i, j](jw) other[i, j](jw)`` of two FRDs of the same shape and grid.

        Parameters
        ----------
        other : FRD
            Same shape and frequency grid (rad/s) as ``self``.
        """
        if not isinstance(other, FRD):
            raise DimensionError(f"elementwise() takes an FRD; got {type(other).__name__}")
        return self._elementwise(other, np.multiply, "elementwise")

    def __neg__(self):
        return -1.0 * self

    def inv(self) -> FRD:
        """Per-frequency matrix inverse; raises DataError where the matrix is singular."""
        self._require_square("inv()")
        m = np.moveaxis(self.response, -1, 0)
        cond = np.linalg.cond(m)
        if not np.all(np.isfinite(cond)) or np.any(cond > 1e14):
            k = int(np.argmax(np.where(np.isfinite(cond), cond, np.inf)))
            raise DataError(f"inv(): matrix is singular at {self.freq_hz[k]:.4g} Hz (condition number {cond[k]:.3g})")
        return FRD(self.omega, np.moveaxis(np.linalg.inv(m), 0, -1), self.outputs, self.inputs)

    def sensitivity(self) -> FRD:
        """``(I + L)^-1`` of a square loop ``L`` (self)."""
        self._require_square("sensitivity()")
        return (FRD.identity(self.omega, self.outputs) + self).inv()

    def complementary_sensitivity(self) -> FRD:
        """Complementary sensitivity ``T = (I + L)^-1 L`` of a square loop ``L`` (self).

        Not named ``feedback``: python-control's ``feedback(sys1, sys2)`` closes a loop around two
        systems; this is the one closed-loop map ``T`` of the loop itself (``S + T = I``).
        """
        return self.sensitivity() @ self

    def interpolate(self, omega_new, method: str = "polar") -> FRD:
        """Interpolate onto ``omega_new`` in log-frequency (no extrapolation).

        ``method='polar'`` (default) interpolates log-magnitude and unwrapped phase, which is
        exact for power laws such as ``1/(m s^2)`` and suits sparse measured bins;
        ``'cartesian'`` interpolates real and imaginary parts (for responses that cross zero).

        Parameters
        ----------
        omega_new : array_like (n_new,)
            New grid, rad/s, inside the data's range.
        method : {'polar', 'cartesian'}
            What is interpolated (see above).
        """
        if method not in ("polar", "cartesian"):
            raise DataError(f"interpolate(): method must be 'polar' or 'cartesian'; got {method!r}")
        w = check_grid(omega_new)
        if w[0] < self.omega[0] * (1 - 1e-12) or w[-1] > self.omega[-1] * (1 + 1e-12):
            raise GridError(f"interpolate(): new grid [{w[0] / 2 / np.pi:.4g}, {w[-1] / 2 / np.pi:.4g}] Hz leaves "
                            f"the data's range [{self.freq_hz[0]:.4g}, {self.freq_hz[-1]:.4g}] Hz")
        x, xn = np.log(self.omega), np.log(np.clip(w, self.omega[0], self.omega[-1]))
        flat = self.response.reshape(-1, self.n_freq)
        if method == "polar" and np.all(np.abs(flat) > 0):
            log_mag = np.log(np.abs(flat))
            phase = np.unwrap(np.angle(flat), axis=-1)
            out = np.array([np.exp(np.interp(xn, x, m) + 1j * np.interp(xn, x, p)) for m, p in zip(log_mag, phase)])
        else:
            out = np.array([np.interp(xn, x, row.real) + 1j * np.interp(xn, x, row.imag) for row in flat])
        return FRD(w, out.reshape(*self.shape, w.size), self.inputs, self.outputs, self.metadata)

    # --- persistence -----------------------------------------------------------------------
    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The FRD as named arrays of a stage's ``.npz``: ``{prefix}_omega`` (rad/s), ``{prefix}_re``
        and ``{prefix}_im`` (the response's real and imaginary parts, ``(n_out, n_in, n_freq)``),
        ``{prefix}_inputs`` and ``{prefix}_outputs`` (names); the inverse of :meth:`from_arrays`.

        Real and imaginary parts are stored apart: the files and the solvers that read them see no
        complex numbers. The metadata is not stored (the stage's JSON summary holds provenance).

        Parameters
        ----------
        prefix : str
            Name prefix of the arrays (``"P"``, ``"C"``, ``"P_grid"``, ...).
        """
        return {f"{prefix}_omega": self.omega, f"{prefix}_re": self.response.real, f"{prefix}_im": self.response.imag,
                f"{prefix}_inputs": np.array(self.inputs), f"{prefix}_outputs": np.array(self.outputs)}

    @classmethod
    def from_arrays(cls, arrays, prefix: str, metadata=None) -> FRD:
        """The FRD that :meth:`to_arrays` stored under ``prefix`` in ``arrays``.

        Parameters
        ----------
        arrays : mapping of str to ndarray
            A stage's arrays (e.g. :meth:`casapeak.results.RunFolder.load_stage`'s second item).
        prefix : str
            Name prefix the FRD was stored under.
        metadata : dict, optional
            Provenance to attach (not stored in the arrays).

        Raises
        ------
        DataError
            When an array of ``prefix`` is missing (naming the missing ones and those present).
        """
        names = [f"{prefix}_{k}" for k in ("omega", "re", "im", "inputs", "outputs")]
        missing = [n for n in names if n not in arrays]
        if missing:
            raise DataError(f"no FRD {prefix!r} in these arrays: {missing} missing; expected {names} "
                            f"(FRD.to_arrays), found {sorted(arrays)}")
        return cls(arrays[f"{prefix}_omega"], arrays[f"{prefix}_re"] + 1j * arrays[f"{prefix}_im"],
                   [str(s) for s in arrays[f"{prefix}_inputs"]], [str(s) for s in arrays[f"{prefix}_outputs"]],
                   metadata)

    def save(self, path) -> Path:
        """Save as ``.npz`` (omega, real, imag, names, JSON metadata), atomically.

        Parameters
        ----------
        path : str or PathLike
            Target ``.npz`` file.
        """
        try:
            meta = json.dumps(self.metadata, sort_keys=True, default=to_jsonable)
        except (TypeError, ValueError) as err:
            raise DataError(f"FRD metadata must be JSON-serialisable to save: {err}") from err
        return atomic_save_npz(path, format_version=np.array(FRD_FILE_VERSION), omega_rad_s=self.omega,
                               response_real=self.response.real, response_imag=self.response.imag,
                               inputs=np.array(self.inputs), outputs=np.array(self.outputs),
                               metadata_json=np.array(meta))

    @classmethod
    def load(cls, path) -> FRD:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no FRD file at {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["format_version"])
                if version != FRD_FILE_VERSION:
                    raise DataError(f"{path}: FRD file version {version}; this casapeak reads {FRD_FILE_VERSION}")
                return cls(z["omega_rad_s"], z["response_real"] + 1j * z["response_imag"],
                           [str(s) for s in z["inputs"]], [str(s) for s in z["outputs"]],
                           json.loads(str(z["metadata_json"])))
        except (KeyError, ValueError, OSError) as err:
            if isinstance(err, DataError):
                raise
            raise DataError(f"{path} is not a casapeak FRD file: {err}") from err

    def __repr__(self) -> str:
        return (f"FRD({self.shape[0]}x{self.shape[1]}, {self.n_freq} points "
                f"{self.freq_hz[0]:.4g}..{self.freq_hz[-1]:.4g} Hz, inputs={list(self.inputs)}, "
                f"outputs={list(self.outputs)})")


def _delays(tau, n, what) -> np.ndarray:
    """Delays in seconds as ``n`` values (a scalar is broadcast), checked finite and >= 0."""
    tau = np.broadcast_to(np.asarray(tau, dtype=float), (n,)) if np.ndim(tau) == 0 else np.asarray(tau, float)
    if tau.shape != (n,):
        raise DimensionError(f"{what}: expected a scalar or {n} values, got shape {tau.shape}")
    if np.any(tau < 0) or not np.all(np.isfinite(tau)):
        raise DataError(f"{what} must be finite and >= 0 seconds; got {tau}")
    return tau


def _common_delay(tau_in: np.ndarray, tau_out: np.ndarray) -> float | None:
    """The delay shared by every element (input plus output delay), or None where they differ."""
    uniform = all(t.size == 0 or np.ptp(t) == 0 for t in (tau_in, tau_out))
    return float((tau_in[0] if tau_in.size else 0.0) + (tau_out[0] if tau_out.size else 0.0)) if uniform else None


def _phasor(tau, w) -> np.ndarray:
    """``exp(-j w tau)``: shape ``w.shape`` for a scalar ``tau``, ``(len(tau), len(w))`` otherwise."""
    wt = np.multiply.outer(tau, w)
    out = np.empty(wt.shape, dtype=complex)
    out.real = np.cos(wt)
    out.imag = -np.sin(wt)
    return out


def transfer_at(A, B, C, D, s, input_delay_s: float = 0.0) -> np.ndarray:
    """``(C (s I - A)^-1 B + D) exp(-s tau)`` at complex ``s`` anywhere in the plane (not only
    ``s = j omega``: the damped transforms of the window predictions sit right of the axis), shape
    ``(p, m, n)``; the modal evaluation of :meth:`FRD.from_state_space`.

    Parameters
    ----------
    A, B, C, D : array_like
        The state space.
    s : array_like of complex, shape (n,)
        Where, 1/s.
    input_delay_s : float
        ``tau``, a delay common to every input, s.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    return _ss_response(A, B, C, D, s, np.exp(-s * float(input_delay_s)) if input_delay_s else None)


def _ss_response(A, B, C, D, s, phasor=None) -> np.ndarray:
    """``(C (s I - A)^-1 B + D) * phasor`` for a vector ``s``; shape (p, m, n_freq).

    Modal form ``A = V diag(lambda) V^-1`` with one step of iterative refinement folded into
    the residues. The plain modal sum loses up to ~1e-8 (relative) on elements 1e6 smaller
    than the diagonal (the stage's couplings at 1 Hz), because ``eig``'s errors of order
    ``eps ||A||`` matter at the slow suspension poles. One refinement step with the
    eigen-residual ``F = V^-1 (A V - V Lambda)`` (independent of ``s``) adds
    ``sum_ij r_i F_ij r_j`` terms (``r_i = 1/(s - lambda_i)``); partial fractions
    ``r_i r_j = (r_i - r_j)/(lambda_i - lambda_j)`` fold the well-separated pairs into the
    residues, and only the (few) close pairs keep their product. The evaluation is then one
    matrix product of the coefficients ``(p m, n + pairs)`` with the basis ``(n + pairs, n_freq)``
    (``r_i`` and the close pairs' ``r_i r_j``), and the error ~1e-11 against a 40-digit solve.
    Near-defective ``A`` (ill-conditioned ``V``, or a spot check at a few frequencies that misses
    1e-10) falls back to batched LU solves. ``phasor`` (shape ``s.shape``), a
    factor common to every element such as a delay, multiplies the basis.
    """
    n = A.shape[0]
    p, m = C.shape[0], B.shape[1]
    common = np.ones(s.size) if phasor is None else phasor
    if n == 0:
        return D[:, :, None] * common[None, None, :]
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > 1e8:
        return _solved_response(A, B, C, D, s) * common[None, None, :]
    VB = np.linalg.solve(V, B)
    VB = VB + np.linalg.solve(V, B - V @ VB)               # what V @ VB misses of B
    CV = C @ V
    F = np.linalg.solve(V, A @ V - V * lam[None, :])        # eigen-residual in modal coordinates
    gap = np.abs(lam[:, None] - lam[None, :])
    close = gap <= 1e-6 * np.maximum(np.abs(lam[:, None]), 1.0)  # includes i == j
    with np.errstate(divide="ignore", invalid="ignore"):
        W = np.where(close, 0.0, F / np.where(close, 1.0, lam[:, None] - lam[None, :]))
    residues = CV[:, :, None] * (VB + W @ VB)[None, :, :] - (CV @ W)[:, :, None] * VB[None, :, :]  # (p, n, m)
    ii, jj = np.nonzero(close)
    pair_coef = CV[:, ii, None] * (F[ii, jj][:, None] * VB[jj, :])[None, :, :]  # (p, n_pairs, m)
    r = 1.0 / (s[None, :] - lam[:, None])                    # (n, k)
    pairs = r[ii] * r[jj]
    if phasor is not None:
        r *= phasor[None, :]
        pairs *= phasor[None, :]
    # two products (residues with r, the close pairs with r_i r_j) instead of one over a
    # concatenated basis: the copy of the basis cost as much as the second product
    resp = residues.transpose(0, 2, 1).reshape(p * m, n) @ r
    if ii.size:
        resp += pair_coef.transpose(0, 2, 1).reshape(p * m, ii.size) @ pairs
    resp = resp.reshape(p, m, s.size)
    if np.any(D):  # most plants are strictly proper: no product for a zero D
        resp += D[:, :, None] * common[None, None, :]
    if not _agrees_with_solves(A, B, C, D, s, common, resp):
        return _solved_response(A, B, C, D, s) * common[None, None, :]
    return resp


#: Elementwise relative error the modal evaluation must reach at the spot checks.
_MODAL_RTOL = 1e-10


def _agrees_with_solves(A, B, C, D, s, common, resp, n_checks: int = 6) -> bool:
    """Spot-check the modal evaluation against LU solves at a few frequencies.

    Near-defective ``A`` (a rigid-body double pole at 0 that ``eig`` splits into +-5e-7j, say)
    can leave ``cond(V)`` moderate while the modal sum loses 1e-7; the check costs a handful
    of small solves and sends such systems to the solve path.
    """
    k = np.unique(np.linspace(0, s.size - 1, min(n_checks, s.size)).round().astype(int))
    ref = _solved_response(A, B, C, D, s[k]) * common[None, None, k]
    scale = np.maximum(np.abs(ref), 1e-300)
    return bool(np.all(np.abs(resp[:, :, k] - ref) <= _MODAL_RTOL * scale))


def _solved_response(A, B, C, D, s) -> np.ndarray:
    """``C (s I - A)^-1 B + D`` by one batched LU solve per frequency; shape (p, m, n_freq)."""
    n = A.shape[0]
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (s.size, *B.shape)))
    return np.moveaxis(C @ X, 0, -1) + D[:, :, None]
