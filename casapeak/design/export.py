"""Export of a design run: complete problem data and results, JSON + NPZ, and an independent re-check.

File format (``format = "casapeak-design"``, ``format_version = 1``). A design folder holds

``design.json``  (UTF-8, strict JSON: a NaN or infinity is null, listed under ``non_finite_as_null``; atomic)
    ``format``, ``format_version``; ``settings`` (DesignSettings fields: gm_db, pm_deg, band_factors,
    alpha_bounds, alpha_rtol, ...); ``sigma``, ``r_m`` (the margin circle, eqs. 2-3);
    ``axes``: one entry per designed axis with ``filters`` (PeakFilterSpec fields),
    ``variants`` (name, crossover_hz), the results (``nlp``, ``cccp``: alpha, alpha_certified, params
    ``[{freq_hz, rho, eta}]``, status, success, worst margin per constraint kind and its frequency,
    timings, every iterate), ``nlp_paper_start`` / ``cccp_paper_start`` (the independent runs) with
    ``cccp_paper_start_outcome``, ``restarts`` (separate, labelled results), ``agreement``,
    ``global_check`` (every run against the exact maximum), ``near_optimal`` (exact rho range),
    ``regime`` (which condition binds), ``tie_break``, ``chosen``, ``peak_frequency`` (how f0 was chosen);
    ``metadata`` (caller's provenance: FMU sha256, operating point, ...), ``versions``.

``design_data.npz``  (``np.load(..., allow_pickle=False)``; complex arrays as ``_re``/``_im`` pairs)
    ``omega_rad_s`` (n_freq,) the design grid;
    ``plant{v}_re``/``_im`` (n, n, n_freq) plant variant v (outputs x inputs x frequency);
    ``controllers{v}_re``/``_im`` (n, n, n_freq) the fixed controllers C for variant v;
    ``axis_names`` (n,) str;
    ``disturbance_abs`` (n_axes_designed, n_freq) ``|d|`` of each designed axis (order of
    ``design.json["axes"]``); ``error_spectrum_re``/``_im``, ``error_spectrum_freq_hz`` and
    ``disturbance_re``/``_im``, ``disturbance_freq_hz`` when given (the scan's spectra on their FFT
    bins; ``disturbance_bins_abs`` is ``|d|`` there, before mapping; ``error_spectrum_axes`` the rows'
    axes; ``doc["axes"][k]["disturbance_mapping"]`` says how ``|d|`` was put onto the grid and
    ``doc["axes"][k]["peak_frequency"]`` how the filter frequency was chosen);
    per designed axis ``a``: ``{a}_lambda{v}`` (n_freq,) interaction index with the band mask applied,
    ``{a}_loop{v}_re``/``_im`` ``P_ii C_i``; ``{a}_weight_abs`` ``|W_S| = alpha |d|`` (eq. 17) at the
    chosen alpha; the dense scan ``{a}_scan_q`` (n_points, 3 n_filters)
    in problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j [rad/s])``, ``{a}_scan_alpha`` and
    ``{a}_scan_stability_margin`` (n_points,).

Re-checking needs nothing from casapeak: with ``s = j omega``, ``Fn = s^2 + 2 rho w0 s + w0^2``,
``Fd = s^2 + 2 eta w0 s + w0^2`` (products over the axis's filters), ``G = P_ii C_i``, the design is
feasible when at every grid point ``r_m |Fd| <= |G Fn + sigma Fd|``, ``lambda |G Fn| <= |G Fn + Fd|``
and ``alpha |d| |Fd| <= |G Fn + Fd|``. :func:`recheck` does exactly that, in numpy only (the margins of
the registry of conditions, :mod:`casapeak.design.conditions`; no casadi).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.atomic import atomic_save_npz, atomic_write_text
from casapeak.strict_json import dumps
from casapeak.design.problem import DesignProblem
from casapeak.exceptions import DataError, ResultsError

__all__ = ["FORMAT", "FORMAT_VERSION", "save_design", "load_design", "filter_polynomials", "recheck",
           "axis_problem_from_export"]

FORMAT = "casapeak-design"
FORMAT_VERSION = 1


def save_design(folder, problem: DesignProblem, designs: dict[str, Any], error_spectrum=None,
                disturbance=None, peak_frequency: dict[str, dict] | None = None) -> tuple[Path, Path]:
    """Write ``design.json`` and ``design_data.npz`` into ``folder`` (atomically; see module docstring).

    Parameters
    ----------
    folder : path
    problem : DesignProblem
    designs : dict axis -> AxisDesign
    error_spectrum : casapeak.spectrum.Spectrum, optional
    disturbance : casapeak.spectrum.DisturbanceSpectrum, optional
        ``d = S^-1 e`` at the FFT bins (``|d|`` before it is mapped onto the grid) and the mapping.
    peak_frequency : dict axis -> dict, optional
        How each axis's filter frequency was chosen (``freq_hz``, ``choice``, ``rule``).
    """
    folder = Path(folder)
    axes = list(problem.design_axes)
    missing = [a for a in axes if a not in designs]
    if missing:
        raise DataError(f"save_design: no result for designed axes {missing}; have {sorted(designs)}")
    arrays: dict[str, np.ndarray] = {"omega_rad_s": problem.omega, "axis_names": np.array(problem.axis_names)}
    for v, (P, C) in enumerate(zip(problem.plants, problem.controllers)):
        arrays[f"plant{v}_re"], arrays[f"plant{v}_im"] = P.response.real, P.response.imag
        arrays[f"controllers{v}_re"], arrays[f"controllers{v}_im"] = C.response.real, C.response.imag
    arrays["disturbance_abs"] = np.vstack([problem.disturbance_abs[a] for a in axes])
    axes_json = []
    for a in axes:
        ap = problem.axis(a)
        for v, var in enumerate(ap.variants):
            arrays[f"{a}_lambda{v}"] = var.lam
            arrays[f"{a}_loop{v}_re"], arrays[f"{a}_loop{v}_im"] = var.loop.real, var.loop.imag
        arrays[f"{a}_weight_abs"] = designs[a].chosen["alpha"] * problem.disturbance_abs[a]
        arrays[f"{a}_scan_q"], arrays[f"{a}_scan_alpha"] = designs[a].scan.Q, designs[a].scan.alpha
        arrays[f"{a}_scan_stability_margin"] = designs[a].scan.stability_margin
        entry = {"axis": a, "filters": [dataclasses.asdict(f) for f in ap.filters],
                 "disturbance_mapping": getattr(disturbance, "mapping", None),
                 "peak_frequency": (peak_frequency or {}).get(a),
                 "variants": [{"name": var.name, "crossover_hz": var.crossover_hz} for var in ap.variants]}
        entry.update(designs[a].to_dict())
        axes_json.append(entry)
    if error_spectrum is not None:
        arrays["error_spectrum_re"] = np.real(error_spectrum.value)
        arrays["error_spectrum_im"] = np.imag(error_spectrum.value)
        arrays["error_spectrum_freq_hz"] = error_spectrum.freq_hz
        arrays["error_spectrum_axes"] = np.array(list(getattr(error_spectrum, "axes", ())), dtype=str)
    if disturbance is not None:
        arrays["disturbance_re"] = np.real(disturbance.bins_value)
        arrays["disturbance_im"] = np.imag(disturbance.bins_value)
        arrays["disturbance_freq_hz"] = disturbance.bins_freq_hz
        arrays["disturbance_bins_abs"] = np.abs(disturbance.bins_value)
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "settings": problem.settings.to_dict(),
           "sigma": problem.sigma, "r_m": problem.r_m, "axes": axes_json, "metadata": problem.metadata,
           "variant_count": len(problem.plants)}
    npz = atomic_save_npz(folder / "design_data.npz", **arrays)
    js = atomic_write_text(folder / "design.json", dumps(doc, indent=1))
    return js, npz


def load_design(folder) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a design folder back: ``(design.json as dict, arrays)``; ResultsError if it is not one.

    Parameters
    ----------
    folder : str or PathLike
        A folder written by :func:`save_design`.
    """
    folder = Path(folder)
    try:
        doc = json.loads((folder / "design.json").read_text())
        with np.load(folder / "design_data.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise ResultsError(f"{folder} is not a readable casapeak design folder: {err}") from err
    if doc.get("format") != FORMAT or doc.get("format_version") != FORMAT_VERSION:
        raise ResultsError(f"{folder}/design.json: format {doc.get('format')!r} v{doc.get('format_version')!r}; "
                           f"expected {FORMAT!r} v{FORMAT_VERSION}")
    return doc, arrays


def filter_polynomials(params, omega) -> tuple[np.ndarray, np.ndarray]:
    """``Fn``, ``Fd`` of eq. (1) multiplied over the filters ``[{freq_hz, rho, eta}, ...]`` at ``s = j omega``
    (numpy only; never divided, since ``Fd`` vanishes at ``w0`` when ``eta = 0``).

    Parameters
    ----------
    params : sequence of {'freq_hz', 'rho', 'eta'}
        The filters.
    omega : array_like (n_freq,)
        Frequencies, rad/s.
    """
    s = 1j * np.asarray(omega, dtype=float)
    Fn = np.ones_like(s)
    Fd = np.ones_like(s)
    for p in params:
        w0 = 2 * np.pi * p["freq_hz"]
        Fn = Fn * (s ** 2 + 2 * p["rho"] * w0 * s + w0 ** 2)
        Fd = Fd * (s ** 2 + 2 * p["eta"] * w0 * s + w0 ** 2)
    return Fn, Fd


def recheck(folder, which: str = "chosen", conditions=None) -> dict[str, dict]:
    """Re-evaluate the exported design with numpy only (no casadi, no casapeak problem code: the
    numpy margins of the registry of conditions, :func:`casapeak.design.conditions.margins`).

    Returns per axis ``{'alpha', 'worst': {kind: (margin, freq_hz)}, 'feasible'}`` where margin is
    ``1 - lhs/rhs`` of the multiplied-through constraints (24), (26), (28) (worst over the variants;
    ``(inf, nan)`` for a condition without rows).
    ``which``: ``"chosen"``, ``"nlp"`` or ``"cccp"``.

    Parameters
    ----------
    folder : str or PathLike
        A folder written by :func:`save_design`.
    which : {'chosen', 'nlp', 'cccp'}
        The design re-evaluated.
    conditions : sequence of Condition, optional
        The conditions checked (default :data:`casapeak.design.conditions.CONDITIONS`).
    """
    from casapeak.design.conditions import LoopData, margins, worst_margins

    doc, arr = load_design(folder)
    w = arr["omega_rad_s"]
    sigma, r_m = doc["sigma"], doc["r_m"]
    out = {}
    for k, ax in enumerate(doc["axes"]):
        res = ax["chosen"] if which == "chosen" else ax[which]
        alpha = res["alpha"] if which == "chosen" else res["alpha_certified"]
        Fn, Fd = filter_polynomials(res["params"], w)
        d = arr["disturbance_abs"][k]
        worst = None
        for v in range(len(ax["variants"])):
            a = ax["axis"]
            G = arr[f"{a}_loop{v}_re"] + 1j * arr[f"{a}_loop{v}_im"]
            loop = LoopData(omega=w, G=G, lam=arr[f"{a}_lambda{v}"], d=d, sigma=sigma, r_m=r_m)
            worst = worst_margins(margins(loop, Fn, Fd, alpha, conditions), w / (2 * np.pi), worst)
        worst = {kind: tuple(mf) for kind, mf in worst.items()}
        out[ax["axis"]] = {"alpha": alpha, "worst": worst,
                           "feasible": all(m >= -1e-9 for m, _ in worst.values())}
    return out


def axis_problem_from_export(folder, axis: str | None = None):
    """The :class:`casapeak.design.problem.AxisProblem` of one designed axis, rebuilt from a design folder.

    The rows are those the design solved: each variant's ``P_ii C_i`` and masked interaction index,
    ``|d|``, the filters, the settings and the margin circle as saved.

    Parameters
    ----------
    folder : path
        A ``design_export`` folder (:func:`save_design`).
    axis : str, optional
        The axis (default the first designed).
    """
    from casapeak.design.problem import AxisProblem, DesignSettings, PeakFilterSpec, Variant

    doc, arrays = load_design(folder)
    names = [a["axis"] for a in doc["axes"]]
    axis = names[0] if axis is None else axis
    if axis not in names:
        raise DataError(f"{folder}: axis {axis!r} was not designed; designed axes are {names}")
    k = names.index(axis)
    entry = doc["axes"][k]
    variants = []
    for v, var in enumerate(entry["variants"]):
        loop = arrays[f"{axis}_loop{v}_re"] + 1j * arrays[f"{axis}_loop{v}_im"]
        lam = arrays[f"{axis}_lambda{v}"]
        variants.append(Variant(var.get("name", f"plant{v}"), loop, lam, lam, float(var.get("crossover_hz", 1.0))))
    fields = set(DesignSettings.__dataclass_fields__)
    st = {key: (tuple(val) if isinstance(val, list) else val) for key, val in doc["settings"].items() if key in fields}
    spec_fields = set(PeakFilterSpec.__dataclass_fields__)
    filters = [PeakFilterSpec(**{key: (tuple(val) if isinstance(val, list) else val) for key, val in f.items()
                                 if key in spec_fields}) for f in entry["filters"]]
    return AxisProblem(axis, arrays["omega_rad_s"], variants, arrays["disturbance_abs"][k], filters,
                       DesignSettings(**st), float(doc["sigma"]), float(doc["r_m"]))
