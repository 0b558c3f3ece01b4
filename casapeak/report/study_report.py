"""The comparison report of a results folder written by :func:`casapeak.pipeline.run_study`.

Reads only the folder (stage summaries, arrays and the design export), so a report can be
re-made later, elsewhere, from the files alone. Figures follow the paper's: Nyquist with the
margin circle and Gershgorin bands before and after (Figs. 5, 7), ``|S|`` against ``1/|W_S|``
(Figs. 6, 8), ``e_x(t)`` without and with the filter (Fig. 9) and its power spectrum (Fig. 10),
plus the plant's Bode matrix, the alpha-versus-rho profile and the exact constraint margins.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from casapeak.design.export import filter_polynomials, load_design
from casapeak.design.solution import package_versions
from casapeak.exceptions import ResultsError
from casapeak.frd import FRD
from casapeak.report import plots
from casapeak.report.document import PAPER_FIGURES, PAPER_TABLE1, comparison_report
from casapeak.results import read_manifest

UNITS = {"x": "m", "y": "m", "z": "m", "theta_z": "rad", "theta_x": "rad", "theta_y": "rad"}

#: How our plant differs from the paper's; printed beside the figures.
PLANT_DIFFERENCE = (
    "The paper's FRD was measured on a real 6-DOF stage; ours comes from the shipped stage FMU "
    "(fmus/stage6dof.fmu: 25 kg chuck, weak suspension, 450/720 Hz flexible modes, actuator and sensor "
    "placement errors, cogging of 30 mm pitch). Its fixed controllers cross over at 50-55 Hz with about "
    "9 dB / 48 deg margins, its cogging amplitude and noise levels are ours, so alpha, rho and the "
    "peak-to-peak values are of the same kind as the paper's but not the same numbers.")


#: The paper's own answer (section 4), for the reader to set ours beside.
PAPER_RESULT = ("The paper (x axis, YALMIP + MOSEK, its measured FRD): one filter at 6.67 Hz, rho = 0.0065, eta = 0, "
                "alpha = 941113; x peak-to-peak error down by about 37 %, the other axes within about 1 %. Where the "
                "sensitivity condition binds decides rho: where it binds next to the line, a narrow filter is "
                "optimal; where it binds at another line (here the cogging's 2nd harmonic at 13.3 Hz), only a wide "
                "filter raises |1 + L| there and rho goes to its bound 1 (studies/paper_two_harmonics.toml adds a "
                "filter at the harmonic).")


def constraint_margins(G, lam, d, Fn, Fd, sigma, r_m, alpha) -> dict[str, np.ndarray]:
    """Exact margins ``1 - lhs/rhs`` of (24), (26), (28) per grid point (>= 0 met)."""
    rhs = np.abs(G * Fn + Fd)
    with np.errstate(divide="ignore", invalid="ignore"):
        return {"circle (20)": 1 - r_m * np.abs(Fd) / np.abs(G * Fn + sigma * Fd),
                "Gershgorin (21)": 1 - lam * np.abs(G * Fn) / rhs,
                "sensitivity (22)": 1 - alpha * d * np.abs(Fd) / rhs}


def _plant_side_versions() -> dict[str, str]:
    from importlib.metadata import version

    return {name: version(name) for name in ("fmpy", "control", "matplotlib")}


def _load(folder: Path, stage: str) -> tuple[dict, dict]:
    js = folder / f"{stage}.json"
    if not js.exists():
        raise ResultsError(f"{folder} has no completed {stage!r} stage; run 'casapeak design' first")
    summary = json.loads(js.read_text())
    npz = folder / f"{stage}.npz"
    arrays = {}
    if npz.exists():
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    return summary, arrays


def study_report(folder: Path, fmt: str = "html") -> list[Path]:
    """Write the figures into ``folder/figures`` and the report(s); return the written paths."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    fig_dir = folder / "figures"
    plant, plant_arr = _load(folder, "plant")
    ctrl, _ = _load(folder, "controllers")
    scan, scan_arr = _load(folder, "scan")
    spec, spec_arr = _load(folder, "spectrum")
    design, design_arr = _load(folder, "design")
    evaluation, eval_arr = _load(folder, "evaluation")
    ident, _ = _load(folder, "identification") if (folder / "identification.json").exists() else ({}, {})
    doc, arr = load_design(folder / "design_export")
    omega = arr["omega_rad_s"]
    f = omega / (2 * np.pi)
    figures = []
    P = FRD(plant_arr["P_omega"], plant_arr["P_re"] + 1j * plant_arr["P_im"],
            [str(s) for s in plant_arr["P_inputs"]], [str(s) for s in plant_arr["P_outputs"]])
    figures.append((plots.bode_matrix(fig_dir / "plant_bode.png", P),
                    "Linearised 6x6 plant FRD of the FMU (with the 150 us loop delay): magnitudes, diagonal "
                    "highlighted, and diagonal phases."))
    solvers, margins, notes = {}, {}, []
    for k, ax in enumerate(doc["axes"]):
        a = ax["axis"]
        G = arr[f"{a}_loop0_re"] + 1j * arr[f"{a}_loop0_im"]
        lam = arr[f"{a}_lambda0"]
        d = arr["disturbance_abs"][k]
        chosen = ax["chosen"]
        Fn, Fd = filter_polynomials(chosen["params"], omega)
        with np.errstate(divide="ignore", invalid="ignore"):
            L_after = G * Fn / Fd
        band = lam > 0
        figures.append((plots.nyquist_margins(fig_dir / f"nyquist_{a}.png", G, L_after, doc["sigma"], doc["r_m"],
                                              lam * np.abs(G), lam * np.abs(L_after), band, axis_name=a,
                                              freq_hz=f),
                        f"Nyquist of L_{a} before and after the peak filter with the 4 dB / 20 deg circle and the "
                        f"Gershgorin bands (f_c/2..2 f_c). {PAPER_FIGURES[5]} {PAPER_FIGURES[7]}"))
        W = chosen["alpha"] * d
        figures.append((plots.sensitivity_vs_weight(fig_dir / f"sensitivity_{a}.png", f, 1 / (1 + G),
                                                    1 / (1 + L_after), W, axis_name=a),
                        f"|S_{a}| without and with the filter against 1/|W_S| = 1/(alpha |d|). "
                        f"{PAPER_FIGURES[6]} {PAPER_FIGURES[8]}"))
        cols = {}
        for label, key in (("NLP (IPOPT)", "nlp"), ("CCCP (Clarabel)", "cccp")):
            res = ax.get(key)
            if not res:
                continue
            cols[label] = {"alpha": res["alpha"], "alpha certified": res["alpha_certified"]}
            for j, p in enumerate(res["params"]):
                tag = "" if len(res["params"]) == 1 else f" (filter {j + 1})"
                cols[label].update({f"f0 [Hz]{tag}": p["freq_hz"], f"rho{tag}": p["rho"], f"eta{tag}": p["eta"]})
            cols[label].update({"status": res["status"], "success": res["success"],
                                "wall time [s]": res["wall_time_s"], "iterates": len(res.get("iterates", []))})
            Fn_s, Fd_s = filter_polynomials(res["params"], omega)
            m = constraint_margins(G, lam, d, Fn_s, Fd_s, doc["sigma"], doc["r_m"], res["alpha_certified"])
            margins[f"{label} [{a}]"] = {kind: (float(np.nanmin(v)), float(f[int(np.nanargmin(v))]))
                                         for kind, v in m.items()}
            figures.append((plots.margin_map(fig_dir / f"margins_{a}_{key}.png", f, m,
                                             title=f"exact constraint margins, {label}, axis {a}"),
                            f"Margins 1 - lhs/rhs of (24), (26), (28) over the grid for the {label} solution "
                            "(>= 0: met)."))
            if key == "cccp" and res.get("iterates"):
                eta_max = [flt["eta_max"] for flt in ax["filters"]]
                figures.append((plots.cccp_history(fig_dir / f"cccp_{a}.png", res["iterates"],
                                                   bracket=res.get("bracket"), midpoint="geometric",
                                                   rtol=doc["settings"]["alpha_rtol"],
                                                   params_of=lambda r, e=eta_max: [
                                                       (r["q"][3 * j], r["q"][3 * j + 1] * e[j])
                                                       for j in range(len(e))]),
                                f"CCCP bisection on alpha and the (rho, eta) iterates, axis {a}."))
        solvers.update({f"{k_} [{a}]": v for k_, v in cols.items()})
        if f"{a}_profile_rho" in design_arr:
            markers = {lab: (ax[key]["params"][0]["rho"], ax[key]["alpha_certified"])
                       for lab, key in (("NLP (IPOPT)", "nlp"), ("CCCP (Clarabel)", "cccp")) if ax.get(key)}
            no = ax["near_optimal"]
            band_rho = tuple(no["rho_range"][0]) if no.get("rho_range") else None
            if band_rho is not None and not all(np.isfinite(band_rho)):
                band_rho = None  # no scan point within the tolerance of the best alpha: no band to shade
            figures.append((plots.alpha_profile(fig_dir / f"alpha_profile_{a}.png", design_arr[f"{a}_profile_rho"],
                                                design_arr[f"{a}_profile_alpha"], band_rho, markers, axis_name=a),
                            f"Largest feasible alpha against rho (eta = 0, f0 fixed), axis {a}: where it is flat, rho "
                            "is not determined by alpha and the tie-break decides."))
        notes += [f"[{a}] {n}" for n in ax.get("notes", [])]
        ag = ax["agreement"]
        notes.append(f"[{a}] NLP vs CCCP: relative alpha difference {ag['alpha_rel_diff']:.3g} "
                     f"(tolerance {ag['tolerance']:.3g}): {ag['explanation']}")
    # time domain (Fig. 9) and spectra (Fig. 10), x axis first
    axes = [str(s) for s in scan["axes"]]
    t_w = eval_arr["t_window"]
    for a in [ax["axis"] for ax in doc["axes"]]:
        i = axes.index(a)
        after = {"eq. (30), steady state": eval_arr["e_steady_state"][i]}
        if "e_time_domain" in eval_arr:
            after["time domain, with build-up"] = eval_arr["e_time_domain"][i]
        figures.append((plots.error_time(fig_dir / f"error_time_{a}.png", t_w, eval_arr["e_window"][i], after,
                                         unit=UNITS.get(a, ""), axis_name=a),
                        f"e_{a}(t) in the constant-velocity window without and with the filter. {PAPER_FIGURES[9]}"))
        from casapeak.spectrum import psd

        spectra = {}
        for label, e in (("without peak filter", eval_arr["e_window"]), ("with (eq. 30)", eval_arr["e_steady_state"]),
                         ("with (time domain)", eval_arr.get("e_time_domain"))):
            if e is not None:
                fp, pp = psd(t_w, e)
                spectra[label] = pp[i]
        figures.append((plots.error_spectrum(fig_dir / f"error_psd_{a}.png", fp, spectra, unit=UNITS.get(a, ""),
                                             axis_name=a, mark_hz=spec["peak_frequency_hz"].get(a)),
                        f"Power spectral density of e_{a} in the window (Welch, Hann). {PAPER_FIGURES[10]}"))
    table1 = {}
    td = evaluation.get("time_domain")
    for a in axes:
        after = {"eq. (30)": evaluation["steady_state"]["with"][a]}
        if td:
            after["time domain"] = td["with"][a]
        table1[a] = {"unit": UNITS.get(a, ""), "before": evaluation["steady_state"]["without"][a], "after": after}
    ok = all(ax["agreement"]["within_tolerance"] for ax in doc["axes"])
    verdict = {"ok": ok, "summary": "; ".join(f"{ax['axis']}: {ax['agreement']['explanation']}" for ax in doc["axes"]),
               "messages": [evaluation["text"]]}
    provenance = {"FMU": plant["fmu"], "FMU sha256": plant["fmu_sha256"], "FMI": plant["fmi_version"],
                  "linearisation": plant["method"], "parameters set": plant["parameters_set"] or "(defaults)",
                  "operating point": plant["operating_point"], "results status": manifest["status"],
                  "casapeak": manifest.get("casapeak_version"),
                  "versions": {**(doc.get("versions") or package_versions()), **_plant_side_versions()}}
    settings = {**design["settings"], "frd source": doc.get("metadata", {}).get("frd_source"),
                "spectrum window": spec["window"], "spectrum mapping": spec["mapping"],
                "FFT bin spacing [Hz]": spec["bin_spacing_hz"], "peak frequency [Hz]": spec["peak_frequency_hz"],
                "scan": scan["setpoint"], "scan seed": scan["seed"]}
    ctrl_rows = "; ".join(f"{a}: f_c {m['crossover_hz']:.3g} Hz, GM {m['gain_margin_db']:.3g} dB, "
                          f"PM {m['phase_margin_deg']:.3g} deg" for a, m in ctrl["margins"].items())
    notes = [f"Fixed controllers without peak filter: {ctrl_rows}.", PAPER_RESULT, *notes, PLANT_DIFFERENCE]
    if ident.get("enabled"):
        worst = max(v["max_magnitude_error_percent"] for v in ident["agreement"]["diagonal"].values())
        worst_ph = max(v["max_phase_error_deg"] for v in ident["agreement"]["diagonal"].values())
        notes.append(f"Identified FRD (closed-loop multisine) against the linearised FRD, diagonal, "
                     f"{ident['agreement']['band_hz'][0]:g}-{ident['agreement']['band_hz'][1]:g} Hz: worst "
                     f"{worst:.3g} % in magnitude and {worst_ph:.3g} deg in phase.")
    rep = comparison_report("casapeak design report: NLP against CCCP, before against after", provenance=provenance,
                            settings=settings, solvers=solvers, margins=margins, verdict=verdict, table1=table1,
                            paper_table1=PAPER_TABLE1, figures=figures, notes=notes)
    written = []
    if fmt in ("html", "both"):
        written.append(rep.write_html(folder / "report.html"))
    if fmt in ("markdown", "both"):
        written.append(rep.write_markdown(folder / "report.md"))
    return written
