"""The one-axis two-mass stage of ``fmus/twomass_fmi2.fmu``: variables and hand-derived matrices.

The FMU is written in C by hand (``fmus/src/twomass_fmi2/twomass.c``, FMI 2.0, Model Exchange
and Co-Simulation); this module is the independent Python statement of the same model, used to
write its ``modelDescription.xml`` and as the known answer in tests.

Model (free-free)::

    m1 x1'' = F   - k (x1 - x2) - c (x1' - x2')      motor mass, driven by the force F
    m2 x2'' = d_F + k (x1 - x2) + c (x1' - x2')      load, disturbance force d_F

States ``(x1, v1, x2, v2)``; inputs ``(F, d_F)``; outputs ``x_motor = x1``, ``x_load = x2`` and
``acc_load = x2''`` (so that ``D`` has a non-zero entry, ``1/m2`` from ``d_F``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from casapeak.exceptions import DataError, UnknownVariableError

#: name -> (value reference, nominal value, unit, description)
PARAMETERS: dict[str, tuple[int, float, str, str]] = {
    "m1": (0, 2.0, "kg", "Motor (driven) mass"),
    "m2": (1, 3.0, "kg", "Load mass"),
    "k": (2, 1.0e5, "N/m", "Stiffness between motor and load"),
    "c": (3, 20.0, "N.s/m", "Damping between motor and load"),
}
#: name -> (value reference, unit, description)
INPUTS: dict[str, tuple[int, str, str]] = {
    "F": (4, "N", "Motor force"),
    "d_F": (5, "N", "Disturbance force on the load"),
}
OUTPUTS: dict[str, tuple[int, str, str]] = {
    "x_motor": (6, "m", "Motor position"),
    "x_load": (7, "m", "Load position"),
    "acc_load": (8, "m/s2", "Load acceleration"),
}
STATES: dict[str, tuple[int, str, str]] = {
    "x1": (9, "m", "Motor position state"),
    "v1": (10, "m/s", "Motor velocity state"),
    "x2": (11, "m", "Load position state"),
    "v2": (12, "m/s", "Load velocity state"),
}
DERIVATIVES_LOCAL: dict[str, tuple[int, str, str]] = {
    "a1": (13, "m/s2", "Motor acceleration (derivative of v1)"),
    "a2": (14, "m/s2", "Load acceleration (derivative of v2)"),
}
#: Internal fixed step bound of the Co-Simulation RK4 integrator (TWOMASS_MAX_STEP_S in the C).
CS_MAX_STEP_S = 1e-5


def _values(parameters: Mapping[str, float] | None) -> dict[str, float]:
    values = {n: v[1] for n, v in PARAMETERS.items()}
    for name, value in (parameters or {}).items():
        if name not in values:
            raise UnknownVariableError(
                f"twomass has no parameter {name!r}; expected one of {sorted(values)}")
        values[name] = float(value)
    if not (values["m1"] > 0 and values["m2"] > 0 and values["k"] >= 0 and values["c"] >= 0):
        raise DataError(f"twomass needs m1 > 0, m2 > 0, k >= 0, c >= 0; got {values}")
    return values


def linear_model(parameters: Mapping[str, float] | None = None) -> dict:
    """Hand-derived ``A, B, C, D`` of the two-mass stage (the model is linear: exact).

    Parameters
    ----------
    parameters : mapping, optional
        Overrides of ``m1`` (kg), ``m2`` (kg), ``k`` (N/m), ``c`` (N s/m).

    Returns
    -------
    dict
        ``A`` (4, 4), ``B`` (4, 2), ``C`` (3, 4), ``D`` (3, 2), ``states``, ``inputs``,
        ``outputs`` (names), ``parameters``.
    """
    p = _values(parameters)
    m1, m2, k, c = p["m1"], p["m2"], p["k"], p["c"]
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-k / m1, -c / m1, k / m1, c / m1],
        [0.0, 0.0, 0.0, 1.0],
        [k / m2, c / m2, -k / m2, -c / m2],
    ])
    B = np.array([[0.0, 0.0], [1.0 / m1, 0.0], [0.0, 0.0], [0.0, 1.0 / m2]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], A[3]])
    D = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0 / m2]])
    return dict(A=A, B=B, C=C, D=D, states=list(STATES), inputs=list(INPUTS), outputs=list(OUTPUTS),
                parameters=p)


def mode_frequency_hz(parameters: Mapping[str, float] | None = None) -> float:
    """Undamped frequency of the motor-load mode, ``sqrt(k (m1 + m2) / (m1 m2)) / (2 pi)`` in Hz."""
    p = _values(parameters)
    return math.sqrt(p["k"] * (p["m1"] + p["m2"]) / (p["m1"] * p["m2"])) / (2 * math.pi)


def step_response_motor_force(t_s: np.ndarray, force_N: float = 1.0,
                              parameters: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
    """Closed-form response to a step ``F = force_N`` at t = 0 from rest (``d_F = 0``).

    Derived by hand in centre-of-mass and relative coordinates: the centre of mass moves as
    ``x_cm = F t^2 / (2 M)`` with ``M = m1 + m2``; the stretch ``r = x1 - x2`` obeys
    ``mu r'' + c r' + k r = mu F / m1`` (``mu = m1 m2 / M``), an underdamped oscillator
    (``c < 2 sqrt(k mu)``) starting at rest, so
    ``r = r_s (1 - exp(-zeta w t) (cos(w_d t) + zeta w / w_d sin(w_d t)))`` with
    ``r_s = F m2 / (k M)``; then ``x1 = x_cm + m2 r / M`` and ``x2 = x_cm - m1 r / M``.

    Parameters
    ----------
    t_s : ndarray
        Times in s (>= 0).
    force_N : float
        Step height in N.

    Returns
    -------
    dict
        ``x_motor``, ``x_load`` (m) and ``acc_load`` (m/s^2), arrays like ``t_s``.
    """
    p = _values(parameters)
    m1, m2, k, c = p["m1"], p["m2"], p["k"], p["c"]
    t = np.asarray(t_s, dtype=float)
    total = m1 + m2
    mu = m1 * m2 / total
    w = math.sqrt(k / mu)
    zeta = c / (2 * math.sqrt(k * mu))
    if not zeta < 1:
        raise DataError(f"closed form assumes an underdamped mode (zeta < 1); got zeta = {zeta:.3g}")
    wd = w * math.sqrt(1 - zeta * zeta)
    r_s = force_N * m2 / (k * total)
    decay = np.exp(-zeta * w * t)
    r = r_s * (1 - decay * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t)))
    # r' = r_s exp(-zeta w t) (w^2 / w_d) sin(w_d t) and r'' from the oscillator equation.
    dr = r_s * decay * (w * w / wd) * np.sin(wd * t)
    ddr = force_N / m1 - (c * dr + k * r) / mu
    x_cm = force_N * t * t / (2 * total)
    return dict(
        x_motor=x_cm + m2 * r / total,
        x_load=x_cm - m1 * r / total,
        acc_load=force_N / total - m1 * ddr / total,
    )
