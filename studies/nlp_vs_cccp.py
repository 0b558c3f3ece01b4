"""Study 3: the exact NLP (IPOPT) against the paper's CCCP over a set of settings.

The plant, the controllers, the scan and the error spectrum are made ONCE by the pipeline
(:func:`casapeak.pipeline.run_study` with the stages up to ``spectrum``, identification off) on
the shipped stage FMU (x axis, the paper's case). Each setting then builds its design problem
directly with :mod:`casapeak.design` (the plant FRD on the setting's grid from the linearised
state space with the loop delay, ``|d| = |S^-1 e|`` with the setting's spectrum mapping) and
runs both solvers from the same start:

- IPOPT: :class:`casapeak.design.NLPSolver` (the exact NLP; more starts only when the first fails);
- CCCP: :class:`casapeak.design.CCCPSolver`, the bisection on alpha of paper section 4.1, from
  the start ``rho0`` - *without* the restart from the dense scan that
  :func:`casapeak.design.design_axis` adds, so that the CCCP's dependence on its start shows;
- a dense scan of the exact ``alpha_star`` over rho (:func:`casapeak.design.scan`), and the exact
  maximum of ``alpha_star`` (:func:`casapeak.design.global_check.exact_maximum`: fine 1-D search
  and refinement) as the global reference;
- the near-optimal range (rho where ``alpha_star >= 0.99 alpha_opt``) from the exact maximum by
  root search (:func:`casapeak.design.near_optimal.near_optimal_range`), the function the design
  and the report use; the CCCP's outcome from its start (converged / stalled / never iterated /
  bracket top feasible, :func:`casapeak.design.crosscheck.cccp_outcome`).

Settings (one at a time from the paper's baseline: 4 dB / 20 deg, 1000 grid points, alpha in
[1e5, 1e7], rho0 = 1e-6, mapping ``interpolate``): stricter margins (6 dB / 30 deg, 8 dB / 40 deg),
grid density 250 / 2000, a wider alpha bracket [1e3, 1e9], CCCP/IPOPT start rho0 = 1e-3, 1e-1,
mapping ``nearest`` / ``band-max``.

The CCCP runs twice: the certified variant and, as its own result, the paper's procedure
(``CCCPSolver.solve(mode="paper")``).

Outputs in ``out_dir``: ``nlp_vs_cccp.html`` (the report: a verdict per setting in words, short
tables, the profiles inline), ``nlp_vs_cccp.{md,csv,json}`` (alpha, rho, eta, iterations, wall time
and agreement of the solvers per setting) and ``alpha_profile_<setting>.png``, the largest
feasible alpha against rho (:meth:`AxisProblem.batch_alpha_star`, ``eta = 0``, ``w0`` fixed) with
both solutions marked, for the baseline and the margin settings. The profile shows where the
optimum is flat, which is why the two solvers can return different rho at the same alpha.

Run: ``python -m studies.nlp_vs_cccp --out results/nlp_vs_cccp`` (``--reduced``: quick).
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.strict_json import dumps
from casapeak.config import default_config, validate
from casapeak.exceptions import InfeasibleError, SolverError
from studies.cases import unique_cases
from studies.tables import cell

#: Stages the pipeline runs once for the whole study.
BASE_STAGES = ("plant", "controllers", "scan", "identification", "spectrum")

COLUMNS = ("setting", "gm_db", "pm_deg", "n_grid", "alpha_min", "alpha_max", "rho0", "mapping", "alpha_scan",
           "alpha_exact", "rho_exact", "alpha_nlp", "rho_nlp", "eta_nlp", "status_nlp", "iter_nlp", "time_nlp_s",
           "alpha_cccp", "rho_cccp", "eta_cccp", "status_cccp", "outcome_cccp", "bisection_steps_cccp", "iter_cccp",
           "conic_solves_cccp", "time_cccp_s", "alpha_rel_diff", "agree", "nlp_gap_to_scan", "cccp_gap_to_scan",
           "alpha_at_rho_min", "flat_rho_lo", "flat_rho_hi", "alpha_cccp_paper", "rho_cccp_paper",
           "outcome_cccp_paper", "iter_cccp_paper", "time_cccp_paper_s", "decided_by_cccp", "exact_proved", "verdict",
           "notes")


@dataclass(frozen=True)
class Setting:
    """One design setting of the comparison."""

    name: str
    gm_db: float = 4.0
    pm_deg: float = 20.0
    n_grid: int = 1000
    alpha_bounds: tuple[float, float] = (1e5, 1e7)
    rho0: float = 1e-6
    mapping: str = "interpolate"
    profile: bool = False     # draw the alpha-versus-rho profile of this setting


def default_settings(reduced: bool = False) -> list[Setting]:
    """The baseline and the one-at-a-time variations (reduced: a coarser grid and five settings).

    8 dB / 40 deg is infeasible on purpose: the loop without peak filter (9.3 dB, 48 deg) does
    not clear that circle, and both solvers must say so.
    """
    b = Setting("baseline", n_grid=300 if reduced else 1000)
    if reduced:
        return [replace(b, profile=True), replace(b, name="margins 6 dB/30 deg", gm_db=6.0, pm_deg=30.0, profile=True),
                replace(b, name="grid 150", n_grid=150), replace(b, name="rho0 1e-1", rho0=1e-1),
                replace(b, name="mapping nearest", mapping="nearest")]
    return [replace(b, profile=True),
            replace(b, name="margins 6 dB/30 deg", gm_db=6.0, pm_deg=30.0, profile=True),
            replace(b, name="margins 7 dB/35 deg", gm_db=7.0, pm_deg=35.0, profile=True),
            replace(b, name="margins 8 dB/40 deg", gm_db=8.0, pm_deg=40.0),
            replace(b, name="grid 250", n_grid=250), replace(b, name="grid 2000", n_grid=2000),
            replace(b, name="alpha [1e3, 1e9]", alpha_bounds=(1e3, 1e9)),
            replace(b, name="rho0 1e-3", rho0=1e-3), replace(b, name="rho0 1e-1", rho0=1e-1),
            replace(b, name="mapping nearest", mapping="nearest"),
            replace(b, name="mapping band-max", mapping="band-max")]


class Base:
    """The measured part, made once: plant state space, controllers, error records, spectrum.

    :meth:`problem` builds the design problem of a :class:`Setting` (cached per grid and mapping).
    """

    def __init__(self, out_dir: Path, reduced: bool, progress: bool, log: Callable[[str], None]):
        from casapeak.pipeline import Study, run_study
        from casapeak.results import RunFolder
        from casapeak.spectrum import error_spectrum, peak_frequency_hz

        cfg = default_config()
        cfg["identification"]["enabled"] = False
        cfg["output"].update(folder=str(out_dir / "base_run"), progress=progress)
        if reduced:
            cfg["scan"]["constant_velocity_s"] = 0.6
            cfg["grid"]["n"] = 300
        self.config = validate(cfg, source="nlp_vs_cccp base")
        t0 = time.perf_counter()
        run_study(self.config, overwrite=True, report=False, stages=BASE_STAGES, log=log)
        self.base_time_s = time.perf_counter() - t0
        self.study = Study(self.config, RunFolder(self.config.output.folder, self.config), progress=False, log=log)
        self.abcd = self.study.plant_abcd()
        self.controllers = self.study.controllers()
        scan_summary, scan = self.study.run.load_stage("scan")
        self.axes = self.study.axes
        self.e_spec = error_spectrum(scan["t_s"], scan["error"], t_window_s=tuple(scan_summary["constant_velocity_window_s"]),
                                     axes=self.axes)
        self.f0_hz = float(peak_frequency_hz(self.e_spec, "x", band=(1.0, 100.0)))
        self._cache: dict = {}

    def _frds(self, n_grid: int, mapping: str):
        from casapeak.frd import FRD, paper_grid_rad_s
        from casapeak.loop import LOOP_DELAY_S
        from casapeak.spectrum import disturbance_spectrum

        key = (n_grid, mapping)
        if key not in self._cache:
            g = self.config.grid
            omega = paper_grid_rad_s(n_grid, g.f_min_hz, g.f_max_hz)
            a = self.abcd
            P = FRD.from_state_space(a["A"], a["B"], a["C"], a["D"], omega, inputs=a["inputs"], outputs=a["outputs"],
                                     input_delay_s=LOOP_DELAY_S)
            C = self.controllers.frd(omega)
            d = disturbance_spectrum(self.e_spec, (P @ C).sensitivity(), mapping=mapping)
            self._cache[key] = (P, C, d.abs)
        return self._cache[key]

    def problem(self, s: Setting):
        """The x-axis :class:`AxisProblem` of setting ``s``."""
        from casapeak.design import DesignProblem, DesignSettings, PeakFilterSpec

        P, C, d_abs = self._frds(s.n_grid, s.mapping)
        spec = PeakFilterSpec(freq_hz=self.f0_hz, rho_min=1e-6, eta_max=1e-9, rho_init=s.rho0, eta_init=0.0)
        settings = DesignSettings(gm_db=s.gm_db, pm_deg=s.pm_deg, alpha_bounds=tuple(s.alpha_bounds))
        return DesignProblem(P, C, d_abs, {"x": spec}, settings).axis("x")


def alpha_profile_data(ap, n_rho: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """``(rho, alpha)``: the largest feasible alpha per rho (eta = 0, w0 fixed); NaN where (20)/(21) fail."""
    spec = ap.filters[0]
    rho = np.logspace(np.log10(spec.rho_min), np.log10(spec.rho_max), n_rho)
    Q = np.array([ap.q_from_params([{"rho": r, "eta": 0.0, "freq_hz": spec.freq_hz}]) for r in rho])
    alpha = ap.batch_alpha_star(Q)
    return rho, np.where(alpha > 0, alpha, np.nan)


def compare(ap, s: Setting) -> tuple[dict, dict]:
    """Both solvers and the dense scan on one problem; returns ``(row, solutions)``."""
    from casapeak.design import CCCPSolver, NLPSolver, scan
    from casapeak.design.crosscheck import cccp_outcome
    from casapeak.design.global_check import exact_maximum
    from casapeak.design.near_optimal import near_optimal_range

    row = {k: None for k in COLUMNS}
    row.update(setting=s.name, gm_db=s.gm_db, pm_deg=s.pm_deg, n_grid=s.n_grid, alpha_min=s.alpha_bounds[0],
               alpha_max=s.alpha_bounds[1], rho0=s.rho0, mapping=s.mapping)
    notes = []
    sc = scan(ap)
    row["alpha_scan"] = float(sc.alpha.max())
    opt = exact_maximum(ap)
    row["alpha_exact"], row["rho_exact"] = (opt.alpha, opt.params[0]["rho"]) if opt.alpha > 0 else (0.0, None)
    sols = {}
    t0 = time.perf_counter()
    try:
        nlp = NLPSolver(ap).solve()
        sols["nlp"] = nlp
        row.update(alpha_nlp=nlp.alpha_certified, rho_nlp=nlp.params[0]["rho"], eta_nlp=nlp.params[0]["eta"],
                   status_nlp=nlp.status, iter_nlp=int(nlp.stats.get("iter_count", 0)))
        notes += [f"IPOPT: {n}" for n in nlp.notes]
    except SolverError as err:
        row["status_nlp"] = "failed"
        notes.append(f"IPOPT failed: {err}")
    row["time_nlp_s"] = time.perf_counter() - t0   # includes building the nlpsol object
    t0 = time.perf_counter()
    try:
        cccp = CCCPSolver(ap).solve()
        sols["cccp"] = cccp
        row.update(alpha_cccp=cccp.alpha_certified, rho_cccp=cccp.params[0]["rho"], eta_cccp=cccp.params[0]["eta"],
                   status_cccp=cccp.status, bisection_steps_cccp=int(cccp.bracket.get("steps", 0)),
                   outcome_cccp=cccp_outcome(cccp, max(opt.alpha, row["alpha_scan"]), ap.settings.alpha_rtol)["status"],
                   iter_cccp=int(cccp.stats.get("n_iterates", 0)), conic_solves_cccp=int(cccp.stats.get("n_conic_solves", 0)))
        notes += [f"CCCP: {n}" for n in cccp.notes]
    except (InfeasibleError, SolverError) as err:
        row["status_cccp"] = f"failed ({type(err).__name__})"
        notes.append(f"CCCP failed: {err}")
    row["time_cccp_s"] = time.perf_counter() - t0   # includes compiling the cvxpy problem
    a_ref = max(opt.alpha, row["alpha_scan"])
    if "cccp" in sols:
        from casapeak.design.crosscheck import _decision_counts

        row["decided_by_cccp"] = ", ".join(f"{k} {v}" for k, v in _decision_counts(sols["cccp"]).items())
    t0 = time.perf_counter()
    try:                    # the CCCP exactly as the paper states it (every alpha from the start, no certificate)
        paper = CCCPSolver(ap).solve(mode="paper")
        sols["cccp_paper"] = paper
        row.update(alpha_cccp_paper=paper.alpha, rho_cccp_paper=paper.params[0]["rho"],
                   outcome_cccp_paper=cccp_outcome(paper, a_ref, ap.settings.alpha_rtol)["status"],
                   iter_cccp_paper=sum(1 for r in paper.iterates if int(r.get("iteration", 0)) >= 1))
    except (InfeasibleError, SolverError) as err:
        row["outcome_cccp_paper"] = "infeasible"
        notes.append(f"CCCP (paper's procedure) found no feasible alpha: {err}")
    row["time_cccp_paper_s"] = time.perf_counter() - t0
    row["exact_proved"] = bool(opt.exact)
    a_n, a_c, a_s = row["alpha_nlp"], row["alpha_cccp"], row["alpha_scan"]
    tol = ap.settings.alpha_rtol
    if a_n is not None and a_c is not None:
        row["alpha_rel_diff"] = abs(a_n - a_c) / max(a_n, a_c)
        row["agree"] = bool(row["alpha_rel_diff"] <= tol)
    if a_s > 0:
        if a_n is not None:
            row["nlp_gap_to_scan"] = (a_s - a_n) / a_s
        if a_c is not None:
            row["cccp_gap_to_scan"] = (a_s - a_c) / a_s
    rho, alpha = alpha_profile_data(ap)
    band = None
    if opt.alpha > 0:
        rng = near_optimal_range(ap, opt.q, opt.alpha, 0.99)
        band = (rng.rho_lo, rng.rho_hi)
        row["flat_rho_lo"], row["flat_rho_hi"] = band
        row["alpha_at_rho_min"] = float(alpha[0]) if np.isfinite(alpha[0]) else None
    else:
        notes.append("no rho satisfies the circle/Gershgorin conditions")
    if row["agree"] is False:
        lower = "CCCP" if a_c < a_n else "IPOPT"
        gap = row["cccp_gap_to_scan"] if lower == "CCCP" else row["nlp_gap_to_scan"]
        notes.append(f"{lower} ends {100 * gap:.3g} % below the dense scan's best alpha (a local optimum / "
                     f"stationary point from rho0 = {s.rho0:g})")
    row["notes"] = "; ".join(notes)
    row["verdict"] = verdict(row)
    return row, {**sols, "profile": (rho, alpha), "band": band, "optimum": opt}


def verdict(row: dict) -> str:
    """One sentence per setting: who reaches the global check's maximum, who does not and why.

    Parameters
    ----------
    row : dict
        A row of :func:`compare` (keys :data:`COLUMNS`).
    """
    a_ex = row["alpha_exact"] or 0.0
    if not a_ex:
        return ("No filter satisfies the circle and Gershgorin conditions (20)-(21) here: "
                + ("both solvers say so." if row["alpha_nlp"] is None and row["alpha_cccp"] is None
                   else "a solver still answered (see the notes)."))
    parts = []
    for key, rho_key, label in (("alpha_nlp", "rho_nlp", "IPOPT"), ("alpha_cccp", "rho_cccp", "the certified CCCP"),
                                ("alpha_cccp_paper", "rho_cccp_paper", "the CCCP as the paper states it")):
        a, rho = row[key], row[rho_key]
        if a is None:
            parts.append(f"{label} gave no answer")
        elif a >= 0.99 * a_ex:
            parts.append(f"{label} reaches it ({100 * (a / a_ex - 1):+.2g} %)")
        else:
            why = ("it barely left its start: a stationary point of the linearisation, where |V| has almost no "
                   "slope in rho" if rho is not None and row.get("rho0") and rho <= 10 * row["rho0"]
                   else "a local optimum")
            parts.append(f"{label} stops {100 * (1 - a / a_ex):.3g} % below it at rho {cell(rho)} ({why})")
    proved = "proved within 1 %" if row.get("exact_proved") else "best found"
    return f"Global maximum alpha {a_ex:.4g} ({proved}) at rho {cell(row['rho_exact'])}: " + "; ".join(parts) + "."


# --- outputs --------------------------------------------------------------------------------------


MD_COLUMNS = ("setting", "alpha_scan", "alpha_exact", "rho_exact", "alpha_nlp", "rho_nlp", "eta_nlp", "iter_nlp", "time_nlp_s", "alpha_cccp",
              "rho_cccp", "eta_cccp", "outcome_cccp", "bisection_steps_cccp", "iter_cccp", "time_cccp_s", "alpha_rel_diff", "agree",
              "cccp_gap_to_scan", "alpha_at_rho_min", "flat_rho_lo", "flat_rho_hi")


def markdown_table(rows: Sequence[dict], f0_hz: float | None = None) -> str:
    heads = {"alpha_scan": "alpha (dense scan)", "alpha_exact": "alpha (exact maximum)", "rho_exact": "rho (exact)",
             "outcome_cccp": "CCCP outcome", "iter_nlp": "IPOPT iter", "time_nlp_s": "IPOPT time [s]",
             "bisection_steps_cccp": "bisection steps", "iter_cccp": "CCCP iterates", "time_cccp_s": "CCCP time [s]",
             "alpha_rel_diff": "|d alpha|/alpha", "cccp_gap_to_scan": "CCCP gap to scan",
             "alpha_at_rho_min": "alpha at rho_min (plateau)", "flat_rho_lo": "rho lo (alpha within 1 %, exact)",
             "flat_rho_hi": "rho hi (alpha within 1 %, exact)"}
    lines = ["| " + " | ".join(heads.get(c, c) for c in MD_COLUMNS) + " |", "|" + "---|" * len(MD_COLUMNS)]
    lines += ["| " + " | ".join(cell(r[c]) for c in MD_COLUMNS) + " |" for r in rows]
    lines.append("")
    if f0_hz is not None:
        lines.append(f"x axis, peak filter at f0 = {f0_hz:.4g} Hz (error-spectrum maximum), eta_max = 1e-9, "
                     "rho in [1e-6, 1]. Both solvers start at rho0, eta = 0; the CCCP is NOT restarted.")
    notes = [r for r in rows if r["notes"]]
    if notes:
        lines += ["", "**Notes per setting**:"] + [f"- {r['setting']}: {r['notes']}" for r in notes]
    return "\n".join(lines) + "\n"


def write_tables(rows: Sequence[dict], out_dir: Path, f0_hz: float | None = None) -> dict[str, Path]:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r[k] is None else r[k]) for k in COLUMNS})
    return {"markdown": Path(atomic_write_text(out_dir / "nlp_vs_cccp.md", markdown_table(rows, f0_hz))),
            "csv": Path(atomic_write_text(out_dir / "nlp_vs_cccp.csv", buf.getvalue())),
            "json": Path(atomic_write_text(out_dir / "nlp_vs_cccp.json", dumps(list(rows), indent=2)))}


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_").replace("__", "_")


def run(out_dir, reduced: bool = False, progress: bool = False, settings: Sequence[Setting] | None = None,
        log: Callable[[str], None] = print) -> dict:
    """Compare IPOPT and the CCCP over ``settings`` (default :func:`default_settings`).

    Returns
    -------
    dict
        ``rows`` (one dict per setting, keys :data:`COLUMNS`), ``files`` (table paths),
        ``figures`` (alpha-profile PNGs by setting), ``f0_hz``, ``base_time_s`` (pipeline stages),
        ``wall_time_s``.
    """
    from casapeak.report.plots import draw_alpha_profile, save_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = unique_cases(default_settings(reduced) if settings is None else settings, "setting")
    t0 = time.perf_counter()
    base = Base(out, reduced, progress and sys.stderr.isatty(), log)
    rows, figures, sizes = [], {}, {}
    for s in cases:
        ap = base.problem(s)
        row, sols = compare(ap, s)
        rows.append(row)
        log(f"[{s.name}] scan {row['alpha_scan']:.6g}; IPOPT {cell(row['alpha_nlp'])} (rho {cell(row['rho_nlp'])}); "
            f"CCCP {cell(row['alpha_cccp'])} (rho {cell(row['rho_cccp'])}); agree {cell(row['agree'])}")
        rho, alpha = sols["profile"]
        if s.profile and np.isfinite(alpha).any():
            marks = {lab: (sols[k].params[0]["rho"], sols[k].alpha_certified)
                     for k, lab in (("nlp", "NLP (IPOPT)"), ("cccp", f"CCCP from rho0={s.rho0:g}"),
                                    ("cccp_paper", "CCCP, paper's procedure")) if k in sols}
            if "cccp_paper" in marks:         # its alpha is the one its feasible steps reached
                marks["CCCP, paper's procedure"] = (sols["cccp_paper"].params[0]["rho"], sols["cccp_paper"].alpha)
            marks["exact maximum"] = (sols["optimum"].params[0]["rho"], sols["optimum"].alpha)
            drawn = draw_alpha_profile(rho, alpha, near_optimal_band=sols["band"], markers=marks,
                                       title=f"alpha vs rho: {s.name} (f0 {base.f0_hz:.3g} Hz)")
            figures[s.name] = save_png(drawn, out / f"alpha_profile_{_slug(s.name)}.png")
            sizes[s.name] = (drawn.size_in[0], drawn.smallest_text_pt(draw=False))
    files = write_tables(rows, out, base.f0_hz)
    files["html"] = write_report(rows, figures, out / "nlp_vs_cccp.html", base.f0_hz, sizes)
    return {"rows": rows, "files": files, "figures": figures, "f0_hz": base.f0_hz, "base_time_s": base.base_time_s,
            "wall_time_s": time.perf_counter() - t0}


def write_report(rows: Sequence[dict], figures: dict, path: Path, f0_hz: float | None = None,
                 sizes: dict | None = None) -> Path:
    """The comparison as one self-contained HTML report (``casapeak.report.document.Report``): a verdict
    per setting in words, four short tables (alpha, the filter, effort, what decided the certified
    CCCP's tests) and the alpha profiles inline.

    Parameters
    ----------
    rows : sequence of dict
        :func:`compare`'s rows.
    figures : dict
        Setting name -> alpha-profile PNG.
    path : Path
        The HTML file.
    f0_hz : float, optional
        The filter frequency, Hz.
    sizes : dict, optional
        Setting name -> (drawn width in inches, smallest text in pt) of its figure.
    """
    from casapeak.report.document import Report

    rep = Report("IPOPT against the CCCP: the certified variant and the paper's own procedure")
    rep.paragraph("Each setting changes one thing from the paper's baseline (4 dB / 20 deg, 1000 grid points, alpha "
                  "in [1e5, 1e7], start rho = 1e-6, |d| interpolated between FFT bins) on the shipped stage's x "
                  f"axis{'' if f0_hz is None else f', one peak filter at f0 = {f0_hz:.4g} Hz'}. Three runs per "
                  "setting, each from the paper's start and none restarted: IPOPT on the exact NLP; the certified "
                  "CCCP (each bisection test starts from the best point so far, and the closed-form alpha*(q) of "
                  "the point a test ends at may raise the bracket's lower end); and the CCCP exactly as the paper "
                  "states it (every tested alpha decided by the convex inner approximations from the paper's "
                  "start; the lower end raised only by a feasible step). The reference is the global check's "
                  "maximum of the closed-form alpha*.")
    rep.heading("Verdict per setting", 2)
    rep.summary([(r["setting"], r["verdict"]) for r in rows], caption="In words")
    rep.heading("Tables", 2)
    rep.table(["setting", "global maximum", "IPOPT", "CCCP certified", "CCCP paper's procedure", "paper's outcome"],
              [[r["setting"], r["alpha_exact"], r["alpha_nlp"], r["alpha_cccp"], r["alpha_cccp_paper"],
                r["outcome_cccp_paper"]] for r in rows], caption="alpha of each run (certified) and the global maximum")
    rep.table(["setting", "rho (global)", "rho IPOPT", "rho CCCP", "rho CCCP paper", "rho within 1 % of the maximum"],
              [[r["setting"], r["rho_exact"], r["rho_nlp"], r["rho_cccp"], r["rho_cccp_paper"],
                "" if r["flat_rho_lo"] is None else f"[{r['flat_rho_lo']:.3g}, {r['flat_rho_hi']:.3g}]"] for r in rows],
              caption="the filter's rho: where the optimum is flat the runs may differ in rho at the same alpha")
    rep.table(["setting", "IPOPT iterations", "IPOPT s", "CCCP steps", "CCCP s", "CCCP paper steps", "CCCP paper s"],
              [[r["setting"], r["iter_nlp"], r["time_nlp_s"], r["iter_cccp"], r["time_cccp_s"], r["iter_cccp_paper"],
                r["time_cccp_paper_s"]] for r in rows], caption="effort (times include building each solver)")
    rep.table(["setting", "bisection tests decided by"], [[r["setting"], r["decided_by_cccp"] or ""] for r in rows],
              caption="the certified CCCP: what decided each bisection test (start point, feasible step, "
                      "certificate, infeasible)")
    notes = [(r["setting"], r["notes"]) for r in rows if r["notes"]]
    if notes:
        rep.heading("Notes", 2)
        rep.summary(notes, caption="What the runs reported")
    if figures:
        rep.heading("alpha against rho", 2)
        for name, p in figures.items():
            w_in, text_pt = (sizes or {}).get(name, (None, None))
            rep.figure(p, f"{name}: the largest feasible alpha per rho (eta = 0, w0 fixed), the runs marked",
                       width_in=w_in, min_text_pt=text_pt)
    return Path(rep.write_html(path))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.nlp_vs_cccp", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="examples:\n  python -m studies.nlp_vs_cccp --out results/nlp_vs_cccp\n"
                                        "  python -m studies.nlp_vs_cccp --reduced --out /tmp/nvc")
    ap.add_argument("--out", default="results/nlp_vs_cccp", help="output folder (default: %(default)s)")
    ap.add_argument("--reduced", action="store_true", help="short scan, coarse grid, five settings")
    args = ap.parse_args(argv)
    from casapeak.exceptions import CasapeakError

    try:
        res = run(args.out, reduced=args.reduced, progress=True)
    except CasapeakError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(res["rows"], res["f0_hz"]))
    print(f"tables: {', '.join(str(p) for p in res['files'].values())}; figures: "
          f"{', '.join(str(p) for p in res['figures'].values())}; {res['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
