"""The export's files: JSON, CSV, plain SOS text, MATLAB ``.mat``.

``filters.json`` (strict JSON)::

    {"format": "casapeak-export", "format_version": 1, "sample_rate_hz", "what", "precision",
     "axes": {AXIS: {"sos": [[b0, b1, b2, a0, a1, a2], ...], "gain", "discretisation", "structure",
                     "contents", "filters": [{"freq_hz", "rho", "eta"}, ...], "filter_sections",
                     "realisation": {"structure", "precision", "columns", "coefficients", "gain", "delta_s"},
                     "accuracy": {...}}}}

``sos`` and ``gain`` are the exact discretisation in double (``H = gain prod sections``);
``structure`` is the realisation run by the C code and the FMU, whose ``coefficients`` are as
stored in ``precision`` (Q31: the integers, Q2.30). ``AXIS.sos`` holds the sections as text, the
gain folded into the first numerator (``scipy.signal.sosfilt(numpy.loadtxt("x.sos"), u)``).
``sos.csv``: one row per section, ``axis, section, b0, b1, b2, a0, a1, a2, gain``.
``casapeak_export.mat`` (``scipy.io.savemat``): per axis ``AXIS_sos`` (gain folded),
``AXIS_filters`` (rows ``[f0_hz, rho, eta]``), ``AXIS_num_s`` / ``AXIS_den_s`` (the continuous
filters' polynomials in ``s``, highest power first); ``omega_rad_s``, ``axis_names``, ``P`` (the
plant FRD, n x n x n_freq complex), ``C`` (the fixed controllers' FRD), ``L`` (``P C F`` with the
designed continuous filters), ``L_exported`` (``P C F_x`` with the exported ones) and ``sample_rate_hz``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_bytes, atomic_write_text
from casapeak.strict_json import dumps

__all__ = ["FORMAT", "FORMAT_VERSION", "REALISATION_COLUMNS", "write_json", "write_sos_text", "write_csv", "write_mat"]

FORMAT = "casapeak-export"
FORMAT_VERSION = 1
REALISATION_COLUMNS = {"df2t": ["b0", "b1", "b2", "a1", "a2"], "delta": ["beta2", "gamma1", "gamma0", "alpha1", "alpha0"]}


def _realisation_dict(r) -> dict:
    coef = np.asarray(r.coefficients)
    return {"structure": r.structure, "precision": r.precision, "columns": REALISATION_COLUMNS[r.structure],
            "coefficients": coef.astype(int).tolist() if r.precision == "q31" else coef.astype(float).tolist(),
            "coefficient_scale": 2 ** 30 if r.precision == "q31" else 1, "gain": float(r.gain),
            "delta_s": float(r.delta) if r.structure == "delta" else None}


def write_json(path, exported: dict, sample_rate_hz: float, what: str, precision: str) -> Path:
    """Write ``filters.json`` (module docstring).

    Parameters
    ----------
    path : path
        The file to write.
    exported : dict axis -> casapeak.export.run.AxisExport
        Each axis's sections, realisation and accuracy.
    sample_rate_hz : float
        Hz.
    what : {'filter', 'loop'}
        What was exported.
    precision : str
        The asked precision.
    """
    axes = {}
    for a, e in exported.items():
        axes[a] = {"sos": np.asarray(e.sections.sos).tolist(), "gain": float(e.sections.gain),
                   "discretisation": e.sections.discretisation, "structure": e.realisation.structure,
                   "contents": e.sections.structure, "filters": e.params,
                   "filter_sections": e.sections.filter_sections, "realisation": _realisation_dict(e.realisation),
                   "accuracy": e.accuracy.to_dict(), "tried": [t.to_dict() for t in e.tried]}
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "sample_rate_hz": float(sample_rate_hz), "what": what,
           "precision": precision, "axes": axes}
    return atomic_write_text(Path(path), dumps(doc, indent=1))


def write_sos_text(folder, exported: dict) -> list[Path]:
    """One ``AXIS.sos`` per axis: the sections as text, the gain folded in (module docstring).

    Parameters
    ----------
    folder : path
        Where to write.
    exported : dict axis -> casapeak.export.run.AxisExport
        Each axis's sections.
    """
    paths = []
    for a, e in exported.items():
        buf = io.StringIO()
        np.savetxt(buf, e.sections.scipy_sos(), fmt="%.17g",
                   header=f"axis {a}: {e.sections.structure}, {e.sections.n_sections} second-order section(s) at "
                          f"{e.sections.sample_rate_hz:g} Hz, {e.sections.discretisation}\n"
                          "columns b0 b1 b2 a0 a1 a2 (scipy.signal.sosfilt layout; the gain "
                          f"{e.sections.gain:.17g} is in the first row's b)")
        paths.append(atomic_write_text(Path(folder) / f"{a}.sos", buf.getvalue()))
    return paths


def write_csv(path, exported: dict) -> Path:
    """``sos.csv``: ``axis, section, b0, b1, b2, a0, a1, a2, gain`` (module docstring).

    Parameters
    ----------
    path : path
        The file to write.
    exported : dict axis -> casapeak.export.run.AxisExport
        Each axis's sections.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["axis", "section", "b0", "b1", "b2", "a0", "a1", "a2", "gain"])
    for a, e in exported.items():
        for k, row in enumerate(np.asarray(e.sections.sos)):
            w.writerow([a, k, *(f"{v:.17g}" for v in row), f"{e.sections.gain:.17g}"])
    return atomic_write_text(Path(path), buf.getvalue())


def write_mat(path, exported: dict, sample_rate_hz: float, frd: dict) -> Path:
    """``casapeak_export.mat`` for MATLAB (module docstring).

    Parameters
    ----------
    path : path
        The file to write.
    exported : dict axis -> casapeak.export.run.AxisExport
        Each axis's sections and continuous filters.
    sample_rate_hz : float
        Hz.
    frd : dict
        ``omega_rad_s``, ``axis_names``, ``P``, ``C``, ``L``, ``L_exported`` (see module docstring).
    """
    import scipy.io

    data = {"sample_rate_hz": float(sample_rate_hz), **frd}
    for a, e in exported.items():
        data[f"{a}_sos"] = e.sections.scipy_sos()
        data[f"{a}_filters"] = np.array([[p["freq_hz"], p["rho"], p["eta"]] for p in e.params])
        num, den = np.array([1.0]), np.array([1.0])
        for p in e.params:
            w0 = 2 * np.pi * p["freq_hz"]
            num = np.polymul(num, [1.0, 2 * p["rho"] * w0, w0 * w0])
            den = np.polymul(den, [1.0, 2 * p["eta"] * w0, w0 * w0])
        data[f"{a}_num_s"], data[f"{a}_den_s"] = num, den
    buf = io.BytesIO()
    scipy.io.savemat(buf, data, do_compression=True, oned_as="row")
    return atomic_write_bytes(Path(path), buf.getvalue())
