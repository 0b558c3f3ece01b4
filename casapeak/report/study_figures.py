"""The figures of a study report: what each shows, from which stage files, drawn once.

:func:`axis_loops` rebuilds every designed axis's loop from the design export alone
(``G = P_ii C_i`` with the loop delay, the interaction index ``lambda``, ``|d|``, each solver's
filter ``F = Fn / Fd`` of eq. (1)). :func:`figure_specs` lists the report's figures as
:class:`FigureSpec` (a name, a caption citing the equations its panels show, the stages whose
files it is drawn from, and a function that draws it). :func:`draw_figures` draws and saves
them, and skips a figure whose PNG exists and whose key (the sha256 of its stage files as the
manifest lists them, the versions of casapeak and matplotlib, and the resolution) is unchanged: a
report re-made from unchanged inputs redraws nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np

import casapeak
from casapeak.atomic import atomic_write_text
from casapeak.design.export import filter_polynomials
from casapeak.docstrings import shared_parameters
from casapeak.frd import FRD
from casapeak.report import plots
from casapeak.report.controller_figures import designed_controller_specs
from casapeak.report.document import PAPER_FIGURES
from casapeak.report.figure_spec import FigureSpec
from casapeak.report.numbers import number
from casapeak.report.plant_facts import PlantFacts, plant_facts
from casapeak.report.run_files import RunFiles, load_stage
from casapeak.results import read_manifest
from casapeak.safe_names import file_stem, inside
from casapeak.spectrum import psd

__all__ = ["AxisLoop", "FigureSpec", "DrawnFigure", "figure_path", "axis_loops", "constraint_margins", "constraint_label",
           "alpha_certified", "figure_specs", "draw_figures", "SOLVER_LABELS", "low_frequency_peak_hz", "run_plant_facts",
           "bode_cell_in", "plant_figure_spec", "draw_plant_figure"]

log = logging.getLogger(__name__)

#: How the report names each solver's result.
SOLVER_LABELS = {"nlp": "NLP (IPOPT)", "cccp": "CCCP (Clarabel)"}

#: Constraint names as the report shows them, with the equation of the paper each one is.
CONSTRAINTS = {"circle": "circle (20)", "gershgorin": "Gershgorin (21)", "sensitivity": "sensitivity (22)"}

_INDEX = "index.json"

# Texts shared by the docstrings (casapeak.docstrings), written once: the loop terms of an axis
# (AxisLoop's attributes and constraint_margins' parameters) and the results folder read.
_LOOP_TERMS = """\
G : complex ndarray, shape (n_freq,)
    ``P_ii C_i``, the axis's open loop without peak filter, with the loop delay (dimensionless).
lam : ndarray, shape (n_freq,)
    The interaction index ``lambda`` of eqs. (9)-(11) with the band mask applied: 0 outside the
    Gershgorin band (paper: ``f_c/2 <= f < 2 f_c``), where (21) does not apply.
d : ndarray, shape (n_freq,)
    ``|d|``, the disturbance magnitude of eq. (15) on the grid (``alpha`` carries the scale,
    ``|W_S| = alpha |d|``, eq. (17)).
sigma, r_m : float
    The margin circle of eqs. (2)-(3): centre ``-sigma``, radius ``r_m`` (dimensionless)."""
_RUN = """\
run : casapeak.report.run_files.RunFiles
    The results folder's files, as read by :class:`~casapeak.report.run_files.RunFiles`."""


@dataclass
@shared_parameters(loop_terms=_LOOP_TERMS)
class AxisLoop:
    """One designed axis, rebuilt from the design export (arrays on the design grid).

    Attributes
    ----------
    axis : str
        The axis name (e.g. ``'x'``).
    index : int
        Its position in ``design.json["axes"]`` (and the row of ``disturbance_abs``).
    result : dict
        That axis's entry of ``design.json`` (filters, each solver's result, the chosen one).
    omega : ndarray, shape (n_freq,)
        The design grid, rad/s.
    {{loop_terms}}
    C : complex ndarray, shape (n_freq,)
        ``C_i``, the axis's fixed controller.
    filters : dict of str to (ndarray, ndarray)
        ``Fn``, ``Fd`` of eq. (1) on the grid (complex, products over the axis's filters) by key:
        ``'chosen'`` and each solver that ran (``'nlp'``, ``'cccp'``).
    """

    axis: str
    index: int                    # position in design.json["axes"]
    result: dict                  # that axis's entry of design.json
    omega: np.ndarray             # rad/s
    G: np.ndarray                 # P_ii C_i with the loop delay, complex
    C: np.ndarray                 # C_i, complex
    lam: np.ndarray               # interaction index with the band mask (0 outside the band)
    d: np.ndarray                 # |d|, the disturbance magnitude on the grid
    sigma: float
    r_m: float
    filters: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # key -> (Fn, Fd)

    @property
    def freq_hz(self) -> np.ndarray:
        """The design grid in Hz, shape (n_freq,)."""
        return self.omega / (2 * np.pi)

    def F(self, key: str = "chosen") -> np.ndarray:
        """``F = Fn / Fd`` of ``key``'s filter (inf where an undamped filter's pole is on the grid).

        Parameters
        ----------
        key : str
            ``'chosen'`` (default) or a solver that ran (``'nlp'``, ``'cccp'``); a key of
            :attr:`filters` (KeyError otherwise).

        Returns
        -------
        complex ndarray, shape (n_freq,)
            ``F(j omega)`` on the design grid (dimensionless).
        """
        Fn, Fd = self.filters[key]
        with np.errstate(divide="ignore", invalid="ignore"):
            return Fn / Fd

    def L(self, key: str = "chosen") -> np.ndarray:
        """``G F``, the open loop ``P_ii C_i F_i`` with ``key``'s filter.

        Parameters
        ----------
        key : str
            ``'chosen'`` (default) or a solver that ran (``'nlp'``, ``'cccp'``), as for :meth:`F`.

        Returns
        -------
        complex ndarray, shape (n_freq,)
            The loop on the design grid (dimensionless; non-finite where :meth:`F` is).
        """
        return self.G * self.F(key)


@shared_parameters(run=_RUN)
def axis_loops(run: RunFiles) -> list[AxisLoop]:
    """Every designed axis of the export, with the chosen filter and each solver's.

    Parameters
    ----------
    {{run}}

    Returns
    -------
    list of AxisLoop
        In the order of ``design.json["axes"]``, each from the first plant variant's loop.
    """
    doc, arr = run.design_doc, run.design_arrays
    omega = arr["omega_rad_s"]
    names = [str(s) for s in arr["axis_names"]]
    C_all = arr["controllers0_re"] + 1j * arr["controllers0_im"]
    out = []
    for k, ax in enumerate(doc["axes"]):
        a = ax["axis"]
        i = names.index(a)
        loop = AxisLoop(a, k, ax, omega, arr[f"{a}_loop0_re"] + 1j * arr[f"{a}_loop0_im"], C_all[i, i],
                        arr[f"{a}_lambda0"], arr["disturbance_abs"][k], float(doc["sigma"]), float(doc["r_m"]))
        loop.filters["chosen"] = filter_polynomials(ax["chosen"]["params"], omega)
        for key in SOLVER_LABELS:
            if ax.get(key):
                loop.filters[key] = filter_polynomials(ax[key]["params"], omega)
        out.append(loop)
    return out


@shared_parameters(loop_terms=_LOOP_TERMS)
def constraint_margins(G, lam, d, Fn, Fd, sigma, r_m, alpha, conditions=None) -> dict[str, np.ndarray]:
    """Normalised margins ``1 - lhs/rhs`` of (20), (21), (22) per grid point (>= 0: met).

    Each condition is multiplied through by ``|Fd|`` (the paper's (24), (26), (28)) so that an
    undamped filter's pole on the grid is no division by zero:
    (20) ``r_m |Fd| <= |G Fn + sigma Fd|``, (21) ``lambda |G Fn| <= |G Fn + Fd|``,
    (22) ``alpha |d| |Fd| <= |G Fn + Fd|``. For (20) the margin is ``1 - r_m / |L F + sigma|``.
    A margin is NaN where its condition has no row: (21) outside the Gershgorin band (``lambda = 0``
    there: the condition does not apply), (22) where ``|d| = 0``. The conditions are those of the
    registry (:func:`casapeak.design.conditions.margins`).

    Parameters
    ----------
    {{loop_terms}}
    Fn, Fd : complex ndarray, shape (n_freq,)
        The filter's numerator and denominator of eq. (1) on the grid
        (:func:`casapeak.design.export.filter_polynomials`).
    alpha : float
        The sensitivity weight's scale in (22) (dimensionless).
    conditions : sequence of Condition, optional
        The conditions (default :data:`casapeak.design.conditions.CONDITIONS`).

    Returns
    -------
    dict of str to ndarray
        The margins by constraint name as the report shows it (:data:`CONSTRAINTS`' values; a
        condition without one as ``"name (eq)"``), each shape (n_freq,), dimensionless.
    """
    from casapeak.design.conditions import LoopData, frequency_conditions, margins

    loop = LoopData(omega=None, G=np.asarray(G), lam=np.asarray(lam), d=np.asarray(d), sigma=sigma, r_m=r_m)
    m = margins(loop, np.asarray(Fn), np.asarray(Fd), alpha, conditions)
    return {constraint_label(c): m[c.name] for c in frequency_conditions(conditions)}


def constraint_label(cond) -> str:
    """The report's name of a condition: :data:`CONSTRAINTS`' entry, else ``"name (eq)"``.

    Parameters
    ----------
    cond : Condition
        A condition of the registry (:mod:`casapeak.design.conditions`).
    """
    return CONSTRAINTS.get(cond.name, f"{cond.name} {cond.equation}")


def alpha_certified(loop: AxisLoop, params) -> float:
    """The largest alpha for which the filter ``params`` meets (20)-(22) on the whole grid; 0 when
    (20) or (21) fails (eq. (22) solved for alpha: ``min |G Fn + Fd| / (|d| |Fd|)``).

    Parameters
    ----------
    loop : AxisLoop
        The axis whose loop, ``lambda``, ``|d|`` and margin circle are checked against.
    params : sequence of dict
        The axis's filters ``[{'freq_hz', 'rho', 'eta'}, ...]`` (f0 in Hz, rho and eta
        dimensionless), as in ``design.json``.

    Returns
    -------
    float
        The certified alpha (dimensionless): the minimum over the grid points where the ratio is
        defined (NaN points are passed over).
    """
    from casapeak.design.conditions import LoopData, alpha_limit, stability_conditions

    Fn, Fd = filter_polynomials(params, loop.omega)
    m = constraint_margins(loop.G, loop.lam, loop.d, Fn, Fd, loop.sigma, loop.r_m, 0.0)
    if any(np.any(m[constraint_label(c)][np.isfinite(m[constraint_label(c)])] < 0) for c in stability_conditions()):
        return 0.0
    data = LoopData(omega=loop.omega, G=loop.G, lam=loop.lam, d=loop.d, sigma=loop.sigma, r_m=loop.r_m)
    return float(np.nanmin(alpha_limit(data, Fn, Fd)))


def low_frequency_peak_hz(P: FRD, i: int, below_hz: float = 10.0) -> float | None:
    """Frequency of an interior maximum of ``|P_ii|`` below ``below_hz`` (a low resonance), or None.

    Parameters
    ----------
    P : casapeak.frd.FRD
        The plant.
    i : int
        The diagonal element (axis) to look at.
    below_hz : float
        Upper end of the search, Hz (default 10 Hz).

    Returns
    -------
    float or None
        The frequency in Hz of the largest ``|P_ii|`` among the grid points below ``below_hz``,
        when it is neither the first nor the last of them (and there are at least 3); else None.
    """
    f = P.freq_hz
    m = np.abs(P.response[i, i])
    sel = np.nonzero(f < below_hz)[0]
    if sel.size < 3:
        return None
    k = sel[int(np.argmax(m[sel]))]
    return float(f[k]) if 0 < k < sel[-1] else None




@dataclass
class DrawnFigure:
    """A figure as the report shows it: the PNG, its caption and its drawn size and smallest text.

    Attributes
    ----------
    path : pathlib.Path
        The PNG.
    caption : str
        Its caption.
    width_in, height_in : float
        The figure's size in inches.
    min_text_pt : float
        Its smallest visible text, in points.
    redrawn : bool
        True when it was drawn by this call; False when the PNG of an earlier report was kept.
    """

    path: Path
    caption: str
    width_in: float
    height_in: float
    min_text_pt: float
    redrawn: bool


def _plant_frd(run: RunFiles) -> FRD:
    a = run.arrays["plant"]
    return FRD(a["P_omega"], a["P_re"] + 1j * a["P_im"], [str(s) for s in a["P_inputs"]],
               [str(s) for s in a["P_outputs"]])


@shared_parameters(run=_RUN)
def run_plant_facts(run: RunFiles) -> PlantFacts:
    """The plant of ``run``: its size, names, units and sources (:func:`casapeak.report.plant_facts.plant_facts`).

    Parameters
    ----------
    {{run}}

    Returns
    -------
    PlantFacts
        From the plant stage's summary and, when the scan ran, the scan's.
    """
    return plant_facts(run.summaries["plant"], run.summaries.get("scan"))


def bode_cell_in(n: int) -> tuple[float, float]:
    """Size of one Bode-matrix cell, inches, for an n x n plant: 1.5 x 1.1 in for the 6x6 stage
    (6 columns fit the report's 10 in column), larger for a smaller plant so that its figure is as
    readable (a 1x1 plant gets one 5.4 x 2.6 in panel).

    Parameters
    ----------
    n : int
        The number of rows or columns drawn (values below 1 are taken as 1).

    Returns
    -------
    (float, float)
        Width and height of a cell in inches: ``(max(1.5, 5.4 / n), max(1.1, 2.6 / n))``.
    """
    n = max(int(n), 1)
    return max(1.5, 5.4 / n), max(1.1, 2.6 / n)


def _plant_caption(run: RunFiles, P: FRD) -> str:
    facts = run_plant_facts(run)
    n_out, n_in = P.shape
    if facts.plant_file:
        what = (f"Measured {n_out}x{n_in} plant FRD, from data ({facts.plant_file}, used as measured: any loop "
                "delay is in the data)")
    else:
        how = ("identified open loop on the Co-Simulation-only FMU " + facts.fmu_name +
               " (multisine; there are no equations to linearise)" if facts.identified_open_loop
               else f"linearised from the FMU {facts.fmu_name}")
        delay_us = 1e6 * float(run.summaries["plant"].get("loop_delay_s", 150e-6))
        what = f"{n_out}x{n_in} plant FRD {how}, with the {number(delay_us, digits=3)} us loop delay"
    units = {facts.element_unit(a, c) for a in P.outputs for c in P.inputs}
    unit_text = (f" (magnitude in dB of {units.pop()})" if len(units) == 1 and "" not in units else
                 " (magnitude in dB of each element's output unit per input unit)" if "" not in units else "")
    if n_out * n_in == 1:
        text = f"{what}: its magnitude{unit_text} and phase."
    else:
        text = (f"{what}: the magnitude of every element{unit_text} (diagonal highlighted; a shared dB range, so "
                "the coupling can be read against the diagonal) and the phases of the diagonal.")
    if facts.shipped_stage and "x" in P.outputs:
        f_low = low_frequency_peak_hz(P, P.outputs.index("x"))
        if f_low is not None:
            text += (f" The peak of x/F_x at {number(f_low, 'Hz')} is not a mechanical resonance: it is the "
                     "cogging force's position stiffness, linearised at the operating point x = 0, acting "
                     "on the chuck's mass.")
    return text


def _axis_specs(run: RunFiles, loop: AxisLoop) -> list[FigureSpec]:
    """A designed axis's figures: filter Bode, Nyquist, sensitivity, and where the results hold
    them, the constraint margins, the CCCP history and the alpha profile."""
    specs = [_filter_bode_spec(loop), _nyquist_spec(run, loop), _sensitivity_spec(loop),
             _margins_spec(loop), _cccp_spec(run, loop), _alpha_profile_spec(run, loop)]
    return [spec for spec in specs if spec is not None]


def _filter_bode_spec(loop: AxisLoop) -> FigureSpec:
    a, ax = loop.axis, loop.result
    return FigureSpec(
        f"filter_bode_{a}",
        f"Bode diagrams of the chosen peak filter F_{a} (eq. (1), f0 = "
        f"{' and '.join(number(p['freq_hz'], 'Hz') for p in ax['chosen']['params'])}) and of the fixed controller "
        f"C_{a} without and "
        f"with it (C_{a} F_{a}).",
        ("design",), lambda: plots.draw_filter_bode(loop.freq_hz, loop.F(), loop.C, axis_name=a))


def _nyquist_spec(run: RunFiles, loop: AxisLoop) -> FigureSpec:
    a = loop.axis
    L_after = loop.L()
    band = loop.lam > 0
    gm_db, pm_deg = run.design_doc["settings"]["gm_db"], run.design_doc["settings"]["pm_deg"]
    return FigureSpec(
        f"nyquist_{a}",
        f"Nyquist diagram of L_{a} = P_ii C_i (i = {a}) without and with the chosen peak filter: the margin circle of "
        f"eq. (20) ({number(gm_db, 'dB')} / {number(pm_deg, 'deg')}: L must stay outside it) and the Gershgorin bands of eq. (21) (circles of "
        f"radius lambda |L| around L for f_c/2 <= f < 2 f_c, which must not reach -1). The clearance is the "
        f"distance |L + sigma| - r_m of the curve outside the circle. {PAPER_FIGURES[5]} {PAPER_FIGURES[7]}",
        ("design",), lambda: plots.draw_nyquist_margins(loop.G, L_after, loop.sigma, loop.r_m, loop.lam * np.abs(loop.G),
                                                         loop.lam * np.abs(L_after), band, axis_name=a,
                                                         freq_hz=loop.freq_hz,
                                                         title=None if band.any() else
                                                         f"Nyquist diagram of L_{a} with the margin circle (no "
                                                         "Gershgorin band: lambda = 0, no coupling)"))


def _sensitivity_spec(loop: AxisLoop) -> FigureSpec:
    a = loop.axis
    L_after = loop.L()
    W = loop.result["chosen"]["alpha"] * loop.d
    return FigureSpec(
        f"sensitivity_{a}",
        f"|S_{a}| = |1/(1 + L_{a})| without and with the filter against the bound 1/|W_S| = 1/(alpha |d|) "
        f"(eqs. (17), (22): |S W_S| <= 1 where |S| stays below the bound). {PAPER_FIGURES[6]} {PAPER_FIGURES[8]}",
        ("design",), lambda: plots.draw_sensitivity_vs_weight(loop.freq_hz, 1 / (1 + loop.G), 1 / (1 + L_after), W,
                                                              axis_name=a))


def _margins_spec(loop: AxisLoop) -> FigureSpec | None:
    a, ax = loop.axis, loop.result
    per_solver = {}
    for key, label in SOLVER_LABELS.items():
        res = ax.get(key)
        if res:
            Fn, Fd = loop.filters[key]
            per_solver[label] = constraint_margins(loop.G, loop.lam, loop.d, Fn, Fd, loop.sigma, loop.r_m,
                                                   res["alpha_certified"])
    if not per_solver:
        return None
    return FigureSpec(
        f"margins_{a}",
        f"Normalised margins 1 - lhs/rhs of the conditions (20), (21), (22) over the design grid for each "
        f"solver's filter at its certified alpha (>= 0: met; the smallest is marked): "
        f"(20) 1 - r_m/|L F + sigma|, (21) 1 - lambda |L F|/|1 + L F|, (22) 1 - alpha |d| / |1 + L F|."
        + (" lambda = 0 on the whole grid (a 1x1 plant, or no coupling), so (21) applies nowhere and its panel is empty."
           if not np.any(loop.lam > 0) else ""),
        ("design",), lambda: plots.draw_margin_map(loop.freq_hz, per_solver,
                                                   title=f"Normalised constraint margins, axis {a}"))


def _cccp_spec(run: RunFiles, loop: AxisLoop) -> FigureSpec | None:
    a, ax = loop.axis, loop.result
    cccp = ax.get("cccp")
    if not (cccp and cccp.get("iterates")):
        return None
    eta_max = [flt["eta_max"] for flt in ax["filters"]]

    def params(rec, e=eta_max):
        q = rec["q"]
        return [{"rho": q[3 * j], "eta": q[3 * j + 1] * e[j], "freq_hz": q[3 * j + 2] / (2 * np.pi)}
                for j in range(len(e))]

    return FigureSpec(
        f"cccp_{a}",
        f"CCCP inside the bisection on alpha, axis {a}: the convexified conditions (24)-(29) are solved at "
        "each tested alpha. A diamond is the largest alpha the step's points are certified feasible for on "
        "the whole grid (eq. (22) solved for alpha with (20)-(21) met), which is why alpha_ok can rise above "
        "the alphas tested; iterates are coloured by what their point meets.",
        ("design",), lambda: plots.draw_cccp_history(
            cccp["iterates"], bracket=cccp.get("bracket"), midpoint="geometric",
            rtol=run.design_doc["settings"]["alpha_rtol"],
            params_of=lambda r: [(p["rho"], p["eta"]) for p in params(r)],
            certified_of=lambda r: alpha_certified(loop, params(r)),
            title=f"CCCP inside the bisection on alpha, axis {a}"))


def _alpha_profile_spec(run: RunFiles, loop: AxisLoop) -> FigureSpec | None:
    a, ax = loop.axis, loop.result
    prof_rho, prof_alpha = run.arrays["design"].get(f"{a}_profile_rho"), run.arrays["design"].get(f"{a}_profile_alpha")
    if prof_rho is None or prof_alpha is None:
        return None
    markers = {SOLVER_LABELS[k]: (ax[k]["params"][0]["rho"], ax[k]["alpha_certified"])
               for k in SOLVER_LABELS if ax.get(k)}
    no = ax.get("near_optimal") or {}
    band_rho = tuple(no["rho_range"][0]) if no.get("rho_range") else None
    return FigureSpec(
        f"alpha_profile_{a}",
        f"Largest feasible alpha against rho (eta = 0, f0 fixed), axis {a}: where it is flat, alpha does "
        "not determine rho and the tie-break decides.",
        ("design",), lambda: plots.draw_alpha_profile(prof_rho, prof_alpha, band_rho, markers, axis_name=a))


def _error_specs(run: RunFiles, a: str) -> list[FigureSpec]:
    ev = run.arrays["evaluation"]
    unit = run_plant_facts(run).unit(a)
    axes = [str(s) for s in run.summaries["scan"]["axes"]]
    i = axes.index(a)
    t_w = ev["t_window"]
    after = {"eq. (30), steady state": ev["e_steady_state"][i]}
    if "e_time_domain" in ev:
        after["time domain, with build-up"] = ev["e_time_domain"][i]
    stages = ("scan", "evaluation")
    td_text = (" and in the time domain (the filter switched on at 0 s)" if "e_time_domain" in ev
               else " (no time-domain run: there is no state-space model of this plant)")
    spectra_in = {"without peak filter": ev["e_window"], "with (eq. (30))": ev["e_steady_state"],
                  "with (time domain)": ev.get("e_time_domain")}

    def draw_psd():
        spectra = {}
        for label, e in spectra_in.items():
            if e is not None:
                fp, pp = psd(t_w, e[i])  # this axis's record only
                spectra[label] = pp[0]
        return plots.draw_error_spectrum(fp, spectra, unit=unit, axis_name=a,
                                         mark_hz=run.summaries["spectrum"]["peak_frequency_hz"].get(a))

    return [FigureSpec(f"error_time_{a}",
                       f"e_{a}(t) in the constant-velocity window without and with the filter, the latter by eq. (30) "
                       f"(steady state){td_text}. {PAPER_FIGURES[9]}",
                       stages, lambda: plots.draw_error_time(t_w, ev["e_window"][i], after, unit=unit,
                                                             axis_name=a)),
            FigureSpec(f"error_psd_{a}",
                       f"Power spectral density of e_{a} in the window (Welch, Hann). {PAPER_FIGURES[10]}",
                       stages + ("spectrum",), draw_psd)]


@shared_parameters(run=_RUN)
def figure_specs(run: RunFiles, loops: list[AxisLoop]) -> list[FigureSpec]:
    """The report's figures in the order they are shown.

    The plant's Bode matrix; per designed axis its filter's Bode diagram, Nyquist diagram,
    sensitivity, and, where the export holds them, the constraint margins, the CCCP history and
    the alpha profile; then per axis the error in time and its power spectrum; for preset "designed"
    the controllers' Bode and Nyquist diagrams (:mod:`casapeak.report.controller_figures`).

    Parameters
    ----------
    {{run}}
    loops : list of AxisLoop
        The designed axes (:func:`axis_loops` of ``run``).

    Returns
    -------
    list of FigureSpec
        Not yet drawn: each one's ``draw`` draws it.
    """
    specs = [plant_figure_spec(run)]
    for loop in loops:
        specs += _axis_specs(run, loop)
    specs += designed_controller_specs(run)   # preset "designed" only
    for loop in loops:
        specs += _error_specs(run, loop.axis)
    return specs


@shared_parameters(run=_RUN)
def plant_figure_spec(run: RunFiles) -> FigureSpec:
    """The report's first figure: the plant FRD's Bode matrix (from the plant stage alone).

    Its key depends on the plant stage's files only, so it can be drawn before the other stages
    have run (:func:`draw_plant_figure`).

    Parameters
    ----------
    {{run}}

    Returns
    -------
    FigureSpec
        ``plant_bode``, drawn from the plant stage's FRD.
    """
    P = _plant_frd(run)
    return FigureSpec("plant_bode", _plant_caption(run, P), ("plant",),
                      lambda: plots.draw_bode_matrix(P, cell_in=bode_cell_in(max(P.shape))))


def draw_plant_figure(folder) -> list[DrawnFigure]:
    """Draw the plant's Bode matrix into ``folder/figures`` as soon as the plant stage is complete,
    so that the report, later, finds it drawn (same key as :func:`draw_figures` gives it there).

    The study draws it in a thread while the FMU worker runs the scan and the identification,
    when this process would only wait. Nothing else of the folder is read.

    Parameters
    ----------
    folder : str or os.PathLike
        A results folder whose plant stage is complete (ResultsError otherwise).

    Returns
    -------
    list of DrawnFigure
        The one figure.
    """
    folder = Path(folder)
    run = RunFiles(folder, read_manifest(folder))
    run.summaries["plant"], run.arrays["plant"] = load_stage(folder, "plant")
    return draw_figures(run, [plant_figure_spec(run)], folder / "figures")


def _key(run: RunFiles, spec: FigureSpec, dpi: float) -> str:
    """The figure's cache key: its stage files' sha256, the versions of the code that computes and
    draws it (casapeak, matplotlib) and the resolution."""
    material = {"name": spec.name, "stages": run.stage_digests(spec.stages), "dpi": dpi,
                "casapeak": casapeak.__version__, "matplotlib": matplotlib.__version__}
    return hashlib.sha256(json.dumps(material, sort_keys=True).encode()).hexdigest()


@dataclass
class _Failure:
    name: str
    error: Exception
    traceback: str


@shared_parameters(run=_RUN)
def draw_figures(run: RunFiles, specs: list[FigureSpec], fig_dir: Path,
                 dpi: float = plots.DEFAULT_DPI) -> list[DrawnFigure]:
    """Draw and save each figure, or keep the PNG drawn earlier from the same stage files.

    ``fig_dir/index.json`` records each figure's key, size and smallest text; a figure is
    redrawn when its key differs (the sha256 of its stage files, the versions of casapeak and
    matplotlib, the resolution), its PNG is missing, or the stage files have no sha256 in the
    manifest (then nothing proves they are unchanged). The figures are drawn one after the other
    in this process.

    Parameters
    ----------
    {{run}}
    specs : list of FigureSpec
        The figures (:func:`figure_specs`); each is saved as ``fig_dir/<name>.png``.
    fig_dir : str or os.PathLike
        The folder of the PNGs and of ``index.json`` (made if missing).
    dpi : float
        Resolution in pixels per inch (default :data:`casapeak.report.plots.DEFAULT_DPI`); part of
        each figure's key.

    Returns
    -------
    list of DrawnFigure
        One per spec, in their order.

    Raises
    ------
    CasapeakError or RuntimeError
        When figures fail: the first failure's type, with every failed figure's name and message;
        the figures drawn and the index are written first.
    """
    fig_dir = Path(fig_dir)
    index_file = fig_dir / _INDEX
    try:
        index = json.loads(index_file.read_text()) if index_file.exists() else {}
    except (OSError, json.JSONDecodeError):
        index = {}  # an unreadable index only costs a redraw
    redrawn, failed = set(), []
    for spec in specs:
        key = _key(run, spec, dpi)
        path = figure_path(fig_dir, spec.name)
        known = index.get(spec.name) or {}
        vouched = all(run.stage_digests(spec.stages).values())
        if known.get("key") == key and path.is_file() and vouched:
            continue
        try:
            drawn = spec.draw()
            plots.save_png(drawn, path, dpi)
        except Exception as err:  # noqa: BLE001 - every failed figure is reported below, by name
            failed.append(_Failure(spec.name, err, traceback.format_exc()))
            continue
        w, h = drawn.size_in
        index[spec.name] = {"key": key, "width_in": w, "height_in": h,
                            "min_text_pt": drawn.smallest_text_pt(draw=False)}
        redrawn.add(spec.name)
    atomic_write_text(index_file, json.dumps(index, indent=1, sort_keys=True))
    if failed:
        _raise_failures(failed)
    out = []
    for spec in specs:
        entry = index[spec.name]
        out.append(DrawnFigure(figure_path(fig_dir, spec.name), spec.caption, entry["width_in"], entry["height_in"],
                               entry["min_text_pt"], spec.name in redrawn))
    log.info("report figures: %d drawn, %d kept from an earlier report with the same inputs", len(redrawn),
             len(specs) - len(redrawn))
    return out


def figure_path(fig_dir, name: str) -> Path:
    """The PNG of the figure ``name`` in ``fig_dir``: its file name from :func:`casapeak.safe_names.file_stem`
    (an axis name from an FMU never becomes a path), checked to lie inside ``fig_dir``.

    Parameters
    ----------
    fig_dir : path-like
        The figures folder.
    name : str
        The figure's name, e.g. ``'nyquist_x'`` (``kind_axis``).
    """
    return inside(fig_dir, Path(fig_dir) / f"{file_stem(name)}.png")


def _raise_failures(failed: list[_Failure]) -> None:
    """Raise the first failure's type with every failed figure's name and message."""
    first = failed[0].error
    text = "; ".join(f"figure {r.name}: {r.error}" for r in failed)
    headline = f"{len(failed)} figure{'s' if len(failed) > 1 else ''} could not be drawn: {text}"
    try:
        err = type(first)(headline)
    except Exception:  # noqa: BLE001 - a type that does not take a message
        err = RuntimeError(headline)
    for r in failed:
        if r.traceback:
            err.add_note(f"drawing {r.name}:\n{r.traceback}")
    raise err from first
