"""Small state-space helpers shared by the controller blocks (continuous and discrete).

Everything here works on plain ``(A, B, C, D)`` tuples of 2-D float arrays so that the blocks,
the per-axis controllers and the closed loop (``casapeak.loop``) compose without python-control
objects in the hot path. python-control is used only to cross-check (tests) and for
``to_transfer_function``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

# scipy.signal (0.3-0.6 s of import, most of it scipy.stats) is imported in the two functions that
# use it: the plant stage imports this module through casapeak.loop and needs neither.

from casapeak.exceptions import DimensionError

__all__ = ["StateSpace", "as_ss", "tf_to_ss", "series", "block_diag", "static_gain", "tustin", "ss_response",
           "discrete_response"]

StateSpace = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def as_ss(A, B, C, D) -> StateSpace:
    """Return ``(A, B, C, D)`` as 2-D float arrays with checked shapes (zero states allowed).

    Parameters
    ----------
    A, B, C, D : array_like
        State-space matrices (``A`` n x n, ``B`` n x m, ``C`` p x n, ``D`` p x m).
    """
    D = np.atleast_2d(np.asarray(D, dtype=float))
    p, m = D.shape
    A = np.asarray(A, dtype=float)
    n = int(round(np.sqrt(A.size)))
    if A.size != n * n or (A.ndim == 2 and A.shape[0] != A.shape[1]):
        raise DimensionError(f"A must be square (n, n); got shape {A.shape}")
    A = A.reshape(n, n)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    if B.size != n * m or C.size != p * n:
        raise DimensionError(f"state-space shapes do not fit: A ({n}, {n}), D ({p}, {m}) need B ({n}, {m}) "
                             f"and C ({p}, {n}); got B {B.shape}, C {C.shape}")
    return A, B.reshape(n, m), C.reshape(p, n), D


def tf_to_ss(num, den) -> StateSpace:
    """Controllable canonical realisation of a proper SISO ``num(s)/den(s)`` (``scipy.signal.tf2ss``).

    Coefficients highest power first. Minimal when ``num`` and ``den`` are coprime (the blocks
    only build coprime pairs). Kept by hand around scipy: the improper case raises
    :class:`DimensionError` (scipy raises a bare ValueError), a static gain has zero states
    (scipy returns one state with ``A = 0``, which would add a pole at 0 to every loop built from
    it), and leading zeros of ``num`` are trimmed first (scipy warns ``BadCoefficients`` on them).

    Parameters
    ----------
    num, den : array_like
        Polynomial coefficients in ``s``, highest power first.
    """
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    n = den.size - 1
    num = np.trim_zeros(num, "f")
    if num.size > den.size:
        raise DimensionError(f"improper transfer function: numerator degree {num.size - 1} > denominator degree {n}")
    if num.size == 0:                     # the zero transfer function: its minimal realisation is static
        return static_gain(0.0)
    if n == 0:
        return static_gain(num[0] / den[0])
    from scipy.signal import tf2ss

    A, B, C, D = tf2ss(num, den)
    return A, B, C, D


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """``y = second(first(u))``: the output of ``first`` drives ``second``.

    Parameters
    ----------
    first, second : (A, B, C, D)
        The systems, ``first``'s outputs feeding ``second``'s inputs.
    """
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    if C1.shape[0] != B2.shape[1]:
        raise DimensionError(f"series: first has {C1.shape[0]} outputs, second has {B2.shape[1]} inputs")
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.block([[A1, np.zeros((n1, n2))], [B2 @ C1, A2]])
    B = np.vstack([B1, B2 @ D1])
    C = np.hstack([D2 @ C1, C2])
    D = D2 @ D1
    return A, B, C, D


def block_diag(systems: list[StateSpace]) -> StateSpace:
    """Block-diagonal (parallel, independent channels) interconnection.

    Parameters
    ----------
    systems : list of (A, B, C, D)
        Independent channels, in order.
    """
    A = scipy.linalg.block_diag(*[s[0] for s in systems]) if systems else np.zeros((0, 0))
    B = scipy.linalg.block_diag(*[s[1] for s in systems])
    C = scipy.linalg.block_diag(*[s[2] for s in systems])
    D = scipy.linalg.block_diag(*[s[3] for s in systems])
    n = A.shape[0]
    return A.reshape(n, n), B.reshape(n, -1), C.reshape(-1, n), D


def static_gain(k: float) -> StateSpace:
    """A gain without states, ``(0x0, 0x1, 1x0, [[k]])``.

    Parameters
    ----------
    k : float
        The gain.
    """
    return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[float(k)]])


def tustin(sys: StateSpace, sample_rate_hz: float, prewarp_rad_s: float | None = None) -> StateSpace:
    """Bilinear (Tustin) discretisation ``s = c (z - 1)/(z + 1)``.

    ``c = 2 fs`` without prewarping; with ``prewarp_rad_s = w_p``, ``c = w_p / tan(w_p T / 2)`` so
    the discrete response equals the continuous one exactly at ``w_p`` (a notch or peak then sits
    at its design frequency).

    Parameters
    ----------
    sys : (A, B, C, D)
        State space, 2-D float arrays.
    sample_rate_hz : float
        Sample rate, Hz.
    prewarp_rad_s : float, optional
        Frequency matched exactly, rad/s (none or <= 0: no prewarping).
    """
    A, B, C, D = sys
    T = 1.0 / sample_rate_hz
    if prewarp_rad_s is None or prewarp_rad_s <= 0:
        c = 2.0 / T
    else:
        c = prewarp_rad_s / np.tan(prewarp_rad_s * T / 2.0)
    if A.shape[0] == 0:
        return A.copy(), B.copy(), C.copy(), D.copy()
    # A high-order realisation from transfer-function coefficients (a whole controller as one
    # transfer function) has entries spread over tens of decades, and the solve in the bilinear
    # transform sees rcond ~ 1e-49. Balancing first (a diagonal similarity by powers of 2, exact
    # in floating point, scipy.linalg.matrix_balance) and undoing it after keeps the state basis and
    # leaves well-scaled systems untouched (scale 1).
    _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab, Bb, Cb = A / scale[:, None] * scale[None, :], B / scale[:, None], C * scale[None, :]
    # scipy's generalised bilinear transform (alpha = 1/2) with the equivalent step h = 2/c, so
    # the prewarp is the step's choice; identical to the textbook formulas (tests/test_controllers.py)
    from scipy.signal import cont2discrete

    Ad, Bd, Cd, Dd, _ = cont2discrete((Ab, Bb, Cb, D), 2.0 / c, method="bilinear")
    return Ad * scale[:, None] / scale[None, :], Bd * scale[:, None], Cd / scale[None, :], Dd


def ss_response(sys: StateSpace, s: np.ndarray) -> np.ndarray:
    """``C (s I - A)^-1 B + D`` for a vector of complex ``s``; shape ``(p, m, n)``.

    Batched solves (no python loop over frequencies); the blocks and axis controllers are small.

    Parameters
    ----------
    sys : (A, B, C, D)
        State space, 2-D float arrays.
    s : array_like of complex (n,)
        Points of the complex plane (``j omega`` for a frequency response).
    """
    A, B, C, D = sys
    s = np.asarray(s, dtype=complex).ravel()
    n = A.shape[0]
    if n == 0:
        return np.repeat(D.astype(complex)[:, :, None], s.size, axis=2)
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (s.size, *B.shape)))
    return np.moveaxis(C @ X, 0, -1) + D[:, :, None]


def discrete_response(sys: StateSpace, omega: np.ndarray, sample_rate_hz: float) -> np.ndarray:
    """Discrete ``Cd (z I - Ad)^-1 Bd + Dd`` at ``z = exp(j omega T)``; shape ``(p, m, n_freq)``.

    Parameters
    ----------
    sys : (Ad, Bd, Cd, Dd)
        Discrete state space.
    omega : array_like (n_freq,)
        Frequencies, rad/s.
    sample_rate_hz : float
        Sample rate, Hz.
    """
    z = np.exp(1j * np.asarray(omega, dtype=float) / sample_rate_hz)
    return ss_response(sys, z)
