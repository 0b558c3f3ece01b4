"""The analytic design problems the design tests share (no FMU needed).

``analytic_loop``: P = 1/(m s^2) e^{-s tau} (m = 25 kg, tau = 150 us) with a lead + PI controller
tuned for a 50 Hz crossover; ``smooth_disturbance``: a smooth floor plus a line at 6.67 Hz.
``numpy_ratios``: the constraints (20)-(22) multiplied through by Fd, evaluated with plain numpy
from their definitions in the paper (an independent implementation of what casadi evaluates).
"""

import numpy as np

from casapeak.design.problem import KINDS, AxisProblem, DesignSettings, PeakFilterSpec, Variant
from casapeak.frd import paper_grid_rad_s
from casapeak.margins import circle

__all__ = ["SIGMA", "R_M", "analytic_loop", "smooth_disturbance", "analytic_axis", "numpy_ratios"]

SIGMA, R_M = circle(4.0, 20.0)


def analytic_loop(w, m=25.0, fc=50.0, tau=150e-6):
    s = 1j * w
    wc = 2 * np.pi * fc

    def c0(s):
        return (s / (wc / 3) + 1) / (s / (wc * 3) + 1) * (1 + wc / 10 / s)

    def p(s):
        return 1 / (m * s ** 2) * np.exp(-s * tau)

    k = 1 / abs(c0(1j * wc) * p(1j * wc))
    return p(s), k * c0(s)


def smooth_disturbance(w, f0=6.67, line=3e-5, width_hz=0.3):
    f = w / 2 / np.pi
    return 1e-6 / np.sqrt(1 + (f / 20) ** 2) + line * np.exp(-0.5 * ((f - f0) / width_hz) ** 2)


def analytic_axis(filters=None, settings=None, masses=(25.0,), d=None, lam=None):
    w = paper_grid_rad_s()
    variants = []
    for i, m in enumerate(masses):
        P, C = analytic_loop(w, m=m)
        lv = np.zeros_like(w) if lam is None else lam
        variants.append(Variant(f"m{m:g}", P * C, lv, lv, 50.0))
    return AxisProblem("x", w, variants, smooth_disturbance(w) if d is None else d,
                       filters or [PeakFilterSpec(6.67)], settings or DesignSettings(), SIGMA, R_M)


# The filter polynomials are written out again here on purpose (casapeak/design/export.py has the
# same lines): the reference must not share code with what it checks.
def numpy_ratios(ap, params, alpha):
    """Exact ratios lhs/rhs per kind and variant from the paper's definitions, numpy only."""
    s = 1j * ap.omega
    Fn = np.ones_like(s)
    Fd = np.ones_like(s)
    for p in params:
        w0 = 2 * np.pi * p["freq_hz"]
        Fn = Fn * (s ** 2 + 2 * p["rho"] * w0 * s + w0 ** 2)
        Fd = Fd * (s ** 2 + 2 * p["eta"] * w0 * s + w0 ** 2)
    out = {k: [] for k in KINDS}
    for var in ap.variants:
        G = var.loop
        out["circle"].append(ap.r_m * np.abs(Fd) / np.abs(G * Fn + ap.sigma * Fd))
        out["gershgorin"].append(var.lam * np.abs(G * Fn) / np.abs(G * Fn + Fd))
        out["sensitivity"].append(alpha * ap.disturbance_abs * np.abs(Fd) / np.abs(G * Fn + Fd))
    return {k: np.array(v) for k, v in out.items()}
