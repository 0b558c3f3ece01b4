"""Default fixed controllers for the shipped 6-DOF stage (``fmus/stage_model.py``).

Per axis, in signal order (paper Fig. 2)::

    PID (tamed D) -> disturbance observer -> phase lead -> low-pass -> notch (mode 1) -> notch (mode 2)

Loop shaping against the nominal rigid body ``1/(m s^2)`` (``m`` the mass or inertia of the axis)
with the loop delay ``e^{-s tau}``, ``tau = 150 us``:

- the PID's derivative part is a lead with its zero at ``f_c / beta`` and its pole at ``beta f_c``
  (``beta = 3``, about 53 deg at ``f_c``); its integral zero sits at ``f_c / 8``;
- the disturbance observer's ``Q`` has its corner at ``f_c / 10`` (adds integral action below it,
  about 1 % of the controller gain at ``f_c``);
- a 15 deg phase lead centred at ``f_c`` pays for the low-pass (second order at ``8 f_c``), the
  notches and the delay;
- notches at the two flexible modes (450 Hz, 720 Hz for the nominal stage; -18 dB, zeta_pole 0.25)
  keep the modes below the gain margin even if their participation grows;
- ``kp`` (and with it ``ki``, ``kd``) is solved in closed form so that ``|L(j 2 pi f_c)| = 1`` on the
  nominal plant.

On the shipped linear model (``fmus.stage_model.linear_model()``, 150 us delay) this gives
crossovers at the targets (x, y 55 Hz; the others 50 Hz), gain margins 9.3-9.6 dB (phase
crossover 138-148 Hz), phase margins 48.1-48.9 deg, the Gershgorin band clear of -1 and the
loop outside the 4 dB / 20 deg circle (``tests/test_loop.py`` checks and prints them). The loop
is conditionally stable, as any integral action on a double integrator: the phase also crosses
-180 deg near 11-12 Hz where ``|L|`` is about +14 dB (a gain *reduction* margin of 14 dB).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from casapeak.controllers.axis import AxisController, ControllerSet
from casapeak.controllers.blocks import PID, DisturbanceObserver, LowPass, Notch, PhaseLead
from casapeak.exceptions import SpecificationError

__all__ = ["STAGE_AXES", "DEFAULT_TUNING", "axis_controller", "default_stage_controllers"]

#: Axis order used everywhere (the paper's order).
STAGE_AXES = ("x", "y", "theta_z", "z", "theta_x", "theta_y")

#: Nominal stage values (same names as the stage FMU's parameters) and the tuning knobs.
DEFAULT_TUNING: dict[str, float] = {
    "mass_kg": 25.0,
    "Jxx_kg_m2": 0.20,
    "Jyy_kg_m2": 0.20,
    "Jzz_kg_m2": 0.375,
    "mode1_freq_hz": 450.0,
    "mode2_freq_hz": 720.0,
    "crossover_x_hz": 55.0,
    "crossover_y_hz": 55.0,
    "crossover_theta_z_hz": 50.0,
    "crossover_z_hz": 50.0,
    "crossover_theta_x_hz": 50.0,
    "crossover_theta_y_hz": 50.0,
    "lead_beta": 3.0,             # PID lead: zero at f_c/beta, derivative pole at beta f_c
    "integral_ratio": 8.0,        # PID integral zero at f_c / integral_ratio
    "dob_ratio": 10.0,            # Q corner at f_c / dob_ratio (0 disables the observer)
    "phase_lead_deg": 15.0,       # extra phase lead at f_c (0 disables it)
    "lowpass_ratio": 8.0,         # second-order low-pass at lowpass_ratio f_c
    "notch_zeta_zero": 0.03,
    "notch_zeta_pole": 0.25,
    "tuning_delay_s": 150e-6,     # loop delay assumed when solving kp (casapeak.loop.LOOP_DELAY_S)
}

_MASS_KEY = {"x": "mass_kg", "y": "mass_kg", "z": "mass_kg",
             "theta_x": "Jxx_kg_m2", "theta_y": "Jyy_kg_m2", "theta_z": "Jzz_kg_m2"}


def _value(v):
    # the stage's DEFAULT_PARAMETERS store (value, unit, description) triples
    if isinstance(v, (tuple, list)):
        v = v[0]
    return float(v)


def _resolve(parameters: Mapping | None) -> dict[str, float]:
    p = dict(DEFAULT_TUNING)
    if parameters:
        for k, v in parameters.items():
            if k in p:
                try:
                    p[k] = _value(v)
                except (TypeError, ValueError):
                    raise SpecificationError(f"default_stage_controllers: parameter {k!r} must be a number; "
                                             f"got {v!r}") from None
    return p


def axis_controller(name: str, mass: float, crossover_hz: float, tuning: Mapping[str, float] | None = None
                    ) -> AxisController:
    """The default controller of one axis with nominal mass/inertia ``mass`` crossing over at ``crossover_hz``.

    Parameters
    ----------
    name : str
    mass : float
        kg (translation) or kg m^2 (rotation).
    crossover_hz : float
        Target gain crossover on the nominal plant ``e^{-s tau}/(mass s^2)``, Hz.
    tuning : mapping, optional
        Overrides of :data:`DEFAULT_TUNING` knobs.
    """
    t = _resolve(tuning)
    if not (mass > 0 and math.isfinite(mass)):
        raise SpecificationError(f"axis {name!r}: mass/inertia must be > 0; got {mass!r}")
    if not (crossover_hz > 0 and math.isfinite(crossover_hz)):
        raise SpecificationError(f"axis {name!r}: crossover_hz must be > 0; got {crossover_hz!r}")
    fc = float(crossover_hz)
    wc = 2 * math.pi * fc
    beta = t["lead_beta"]
    if not beta > 1:
        raise SpecificationError(f"lead_beta must be > 1 (zero below, pole above the crossover); got {beta!r}")
    # kp + kd s/(1 + s/wd) = kp (1 + s (1/wd + kd/kp)) / (1 + s/wd): zero at wc/beta, pole at beta wc
    kd_per_kp = beta / wc - 1.0 / (beta * wc)
    ki_per_kp = wc / t["integral_ratio"] if t["integral_ratio"] > 0 else 0.0

    def pid(kp):
        return PID(kp, ki_per_kp * kp, kd_per_kp * kp, beta * fc)

    dob = DisturbanceObserver(mass, fc / t["dob_ratio"]) if t["dob_ratio"] > 0 else None
    post = []
    if t["phase_lead_deg"] > 0:
        post.append(PhaseLead(fc, t["phase_lead_deg"]))
    if t["lowpass_ratio"] > 0:
        post.append(LowPass(t["lowpass_ratio"] * fc, 2, 0.7))
    for key in ("mode1_freq_hz", "mode2_freq_hz"):
        if t[key] > 0:
            post.append(Notch(t[key], t["notch_zeta_zero"], t["notch_zeta_pole"]))

    # Solve |L(j wc)| = 1 for kp: C = post (kp C1 + Q m s^2)/(1 - Q) is affine in kp, C = kp a + b.
    w = np.array([wc])
    plant = np.exp(-1j * wc * t["tuning_delay_s"]) / (mass * (1j * wc) ** 2)
    post_h = np.prod([b.frequency_response(w) for b in post], axis=0) if post else np.ones(1)
    c1 = pid(1.0).frequency_response(w)
    if dob is None:
        a, b = plant * post_h * c1, 0.0 * c1
    else:
        a = plant * post_h * (dob.equivalent_response(w, c1) - dob.equivalent_response(w, 0.0))
        b = plant * post_h * dob.equivalent_response(w, 0.0)
    a, b = complex(a[0]), complex(b[0])
    qa, qb, qc = abs(a) ** 2, 2 * (a * b.conjugate()).real, abs(b) ** 2 - 1.0
    disc = qb * qb - 4 * qa * qc
    kp = (-qb + math.sqrt(disc)) / (2 * qa) if disc >= 0 else -1.0
    if not kp > 0:
        raise SpecificationError(f"axis {name!r}: no positive kp puts the crossover at {fc:g} Hz with this "
                                 "structure (the observer alone already exceeds unit loop gain); lower dob_ratio "
                                 "or raise crossover_hz")
    blocks = [pid(kp)] + ([dob] if dob is not None else []) + post
    return AxisController(name, blocks)


def default_stage_controllers(parameters: Mapping | None = None) -> ControllerSet:
    """The fixed controllers for the shipped stage, axes in :data:`STAGE_AXES` order.

    Parameters
    ----------
    parameters : mapping, optional
        Stage parameters (``mass_kg``, ``Jxx_kg_m2``, ``Jyy_kg_m2``, ``Jzz_kg_m2``,
        ``mode1_freq_hz``, ``mode2_freq_hz``; plain numbers or the stage's ``(value, unit,
        description)`` triples) and/or tuning knobs of :data:`DEFAULT_TUNING`
        (``crossover_<axis>_hz``, ...). Unknown keys are ignored so the stage's whole
        parameter dict can be passed.

    Returns
    -------
    ControllerSet
    """
    t = _resolve(parameters)
    return ControllerSet({a: axis_controller(a, t[_MASS_KEY[a]], t[f"crossover_{a}_hz"], t) for a in STAGE_AXES},
                         STAGE_AXES)
