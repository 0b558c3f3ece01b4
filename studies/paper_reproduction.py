"""Study 1: the paper's x-axis case, end to end on the shipped stage FMU.

Linearised and identified FRD, the constant-velocity scan's error, the disturbance spectrum,
the design by IPOPT and by the CCCP with the paper's settings (1000-point grid, 4 dB / 20 deg,
rho_min = 1e-6, eta_max = 1e-9, start rho = 1e-6 / eta = 0, alpha in [1e5, 1e7], 1 %), eq. (30)
and the time-domain evaluation, and the report with the paper's Figs. 5-10 and Table 1.

Both regimes side by side (:func:`run_both`): the stage as shipped (``studies/paper.toml``: the
widest filter, rho = 1) and the paper's regime as a calibration of our plant
(``studies/paper_regime.toml``: a narrow filter with (22) binding beside the line), each row with
alpha, rho, eta, f0, the binding rows of (22) and why, the x loop's phase margin without and with
the filter, eq. (30), the time domain, the FMU's change and the paper's numbers; written to
``regimes.md`` in the results folder.

Run: ``python -m studies.paper_reproduction --out results/paper`` (or ``casapeak design
studies/paper.toml``, the same study through the command line); ``--both`` for the two regimes
side by side (into ``OUT/paper`` and ``OUT/paper_regime``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.config import load_config
from casapeak.pipeline import run_study
from casapeak.report.document import PAPER_TABLE1

CONFIG = Path(__file__).with_name("paper.toml")
#: The paper's regime as a calibration of our plant (its header says what is changed and why).
REGIME_CONFIG = Path(__file__).with_name("paper_regime.toml")
#: The two regimes of :func:`run_both`: name -> study file.
REGIMES = {"paper": CONFIG, "paper_regime": REGIME_CONFIG}

#: What the paper reports (section 4), for the comparison table.
PAPER = {"alpha": 941113.0, "rho": 0.0065, "eta": 0.0, "freq_hz": 6.67, "x_p2p_change_percent": -37.0}


def reduced_config(config):
    """A smaller version for tests: coarser grid, shorter scan, fewer identification periods (a
    derived StudyConfig; ``config`` is not changed).

    A study whose window must hold whole periods of its line (``spectrum_window = "boxcar"``, as
    studies/paper_regime.toml) keeps its scan and grid (they set the regime: the FFT bins' spacing
    against the grid's); it only skips the identification and the report's figures are left to the
    caller.

    Parameters
    ----------
    config : StudyConfig
        A validated study configuration.
    """
    if config.design.spectrum_window == "boxcar":
        return config.with_values({"identification.enabled": False})
    return config.with_values({"grid.n": 250, "scan.constant_velocity_s": 0.9, "identification.periods": 2})


def run(out_dir, reduced: bool = False, progress: bool = False, overwrite: bool = False, log=print,
        config_path=CONFIG, report: bool = True) -> dict:
    """Run the study into ``out_dir``; return the numbers of the comparison with the paper.

    Parameters
    ----------
    out_dir : path
        The results folder.
    reduced : bool
        :func:`reduced_config` (for tests).
    progress : bool
        Progress bars.
    overwrite : bool
        Replace results of another configuration in ``out_dir``.
    log : callable
        Receives the stages' messages.
    config_path : path
        The study file (default studies/paper.toml).
    report : bool
        Write the study report.

    Returns
    -------
    dict with ``folder``, ``reports``, ``solvers`` (per solver alpha, rho, eta, status),
    ``agreement``, ``table1`` (per axis p2p without, with by eq. (30), with in time, % changes)
    and ``paper`` (the paper's numbers).
    """
    config = load_config(config_path)
    if reduced:
        config = reduced_config(config)
    config = config.with_values({"output.folder": str(Path(out_dir)), "output.progress": progress})
    result = run_study(config, overwrite=overwrite, log=log, report=report)
    design = result.summaries["design"]["axes"]["x"]
    evaluation = result.summaries["evaluation"]
    solvers = {}
    for key in ("nlp", "cccp"):
        s = design.get(key)
        if s:
            p = s["params"][0]
            solvers[key] = {"alpha": s["alpha"], "alpha_certified": s["alpha_certified"], "rho": p["rho"],
                            "eta": p["eta"], "freq_hz": p["freq_hz"], "status": s["status"], "success": s["success"],
                            "wall_time_s": s["wall_time_s"]}
    table1 = {}
    td = evaluation.get("time_domain")
    for axis, before in evaluation["steady_state"]["without"].items():
        row = {"without": before, "with_eq30": evaluation["steady_state"]["with"][axis],
               "change_eq30_percent": evaluation["steady_state"]["change_percent"][axis]}
        if td:
            row.update(with_time_domain=td["with"][axis], change_time_domain_percent=td["change_percent"][axis])
        row["paper"] = PAPER_TABLE1.get(axis)
        table1[axis] = row
    return {"folder": str(result.folder), "reports": [str(p) for p in result.reports], "solvers": solvers,
            "agreement": design["agreement"], "near_optimal": design["near_optimal"], "chosen": design["chosen"],
            "table1": table1, "paper": PAPER, "summary": result.summary_text()}


def binding_rows(folder, rel_tol: float = 1e-3) -> list[dict]:
    """The rows of (22) that bind at a study's chosen design, from its ``design_export``.

    Each row's own limit on alpha is ``|1 + L F| / |d|`` (eq. 22 solved for alpha, ``L`` the loop
    without the filter, ``F`` the chosen filters); the rows within ``rel_tol`` of the smallest
    limit bind.

    Parameters
    ----------
    folder : path
        A results folder (its ``design_export``, :func:`casapeak.design.export.save_design`).
    rel_tol : float
        Relative distance above the smallest limit that still counts as binding.

    Returns
    -------
    list of dict
        ``{"axis", "freq_hz", "alpha_limit", "d_abs"}`` per binding row, by frequency.
    """
    from casapeak.design.export import filter_polynomials, load_design

    doc, arrays = load_design(Path(folder) / "design_export")
    rows = []
    for k, entry in enumerate(doc["axes"]):
        a = entry["axis"]
        w = arrays["omega_rad_s"]
        L0 = arrays[f"{a}_loop0_re"] + 1j * arrays[f"{a}_loop0_im"]
        d = arrays["disturbance_abs"][k]
        Fn, Fd = filter_polynomials(entry["chosen"]["params"], w)
        ok = (d > 0) & (np.abs(Fd) > 0)          # eta = 0 on a grid row: |F| infinite there, never binding
        limit = np.abs(Fd[ok] + L0[ok] * Fn[ok]) / (np.abs(Fd[ok]) * d[ok])
        best = limit.min()
        for i in np.nonzero(limit <= best * (1 + rel_tol))[0]:
            rows.append({"axis": a, "freq_hz": float(w[ok][i] / (2 * np.pi)), "alpha_limit": float(limit[i]),
                         "d_abs": float(d[ok][i])})
    return sorted(rows, key=lambda r: (r["axis"], r["freq_hz"]))


def regime_row(out: dict, axis: str = "x") -> dict:
    """One regime's row of the side-by-side table, from :func:`run`'s result and its folder.

    Parameters
    ----------
    out : dict
        :func:`run`'s result.
    axis : str
        The designed axis.

    Returns
    -------
    dict
        ``alpha``, ``rho``, ``eta``, ``f0_hz`` and ``source`` of the chosen design; ``alpha_ipopt``,
        ``alpha_cccp``, ``alpha_global`` (the global check's best); ``binding`` (the regime's
        condition, its worst row ``binding_hz`` and ``why``), ``binding_rows_hz`` (every row of
        (22) within 0.1 % of the limit); ``rho_interior``; ``rho_near_optimal`` (rho range with
        alpha within 1 %); ``pm_without_deg`` (controllers stage), ``pm_with_deg`` (the dense
        check); ``eq30_percent``, ``time_domain_percent``, ``fmu_percent`` (x changes),
        ``build_up_s`` ``1 / (rho w0)``, ``window`` (what the scan-window condition judged),
        ``verdict``.
    """
    folder = Path(out["folder"])
    design = json.loads((folder / "design.json").read_text())
    ax = design["axes"][axis]
    chosen = ax["chosen"]
    p = chosen["params"][0]
    reg = ax["regime"]
    margins = json.loads((folder / "controllers.json").read_text())["margins"][axis]
    dense = (design.get("dense_check") or {}).get("axes", {}).get(axis, {}).get("margins", {})
    verdict = json.loads((folder / "verdict.json").read_text())
    evaluation = json.loads((folder / "evaluation.json").read_text())
    window = ax.get("window") or {}
    no = ax["near_optimal"]
    return {"alpha": chosen["alpha"], "rho": p["rho"], "eta": p["eta"], "f0_hz": p["freq_hz"],
            "source": chosen["source"], "alpha_ipopt": (ax.get("nlp") or {}).get("alpha_certified"),
            "alpha_cccp": (ax.get("cccp") or {}).get("alpha_certified"),
            "alpha_global": ax["global_check"]["alpha_exact"],
            "binding": reg["binding"], "binding_hz": reg["frequency_hz"], "why": reg["text"],
            "binding_rows_hz": [r["freq_hz"] for r in binding_rows(folder) if r["axis"] == axis],
            "rho_interior": reg["rho_interior"], "rho_near_optimal": list(no["rho_range"][0]),
            "pm_without_deg": margins.get("phase_margin_deg"), "pm_with_deg": dense.get("phase_margin_deg"),
            "eq30_percent": out["table1"][axis]["change_eq30_percent"],
            "time_domain_percent": out["table1"][axis].get("change_time_domain_percent"),
            "fmu_percent": verdict["change_percent"].get("plant"),
            "build_up_s": (evaluation.get("build_up_time_s") or {}).get(axis),
            "window": ("not judged" if not window.get("judged") else
                       f"predicted peak-to-peak {window.get('ratio', float('nan')):.4g} x the one without; "
                       + ("binds" if window.get("binds") else "slack")
                       + ("" if window.get("offered", True) else "; no filter offered")),
            "verdict": verdict["status"]}


#: The paper's column of the side-by-side table (section 4; x change: Table 1, about -37 %).
PAPER_ROW = {"alpha": PAPER["alpha"], "rho": PAPER["rho"], "eta": PAPER["eta"], "f0_hz": PAPER["freq_hz"],
             "binding": "(22)", "why": "beside the line (the grid points next to 6.67 Hz)",
             "eq30_percent": PAPER["x_p2p_change_percent"]}


def side_by_side_markdown(rows: dict) -> str:
    """The regimes' rows (:func:`regime_row`) and the paper's as a Markdown table, one column each.

    Parameters
    ----------
    rows : dict
        Regime name -> :func:`regime_row`.
    """
    from studies.tables import cell as short

    def cell(v):                 # alpha to 8 digits (the paper study's 810596.84 is a checked number)
        return f"{v:.8g}" if isinstance(v, float) and abs(v) >= 1e4 else short(v)

    names = list(rows)
    cols = {**rows, "paper (section 4)": PAPER_ROW}
    lines = ["| | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    fields = [("alpha", "alpha"), ("rho", "rho"), ("eta", "eta"), ("f0, Hz", "f0_hz"), ("chosen by", "source"),
              ("alpha IPOPT / CCCP / global check", None), ("rho interior", "rho_interior"),
              ("rho with alpha within 1 %", "rho_near_optimal"), ("binding condition", "binding"),
              ("worst row, Hz", "binding_hz"), ("rows of (22) within 0.1 %, Hz", "binding_rows_hz"),
              ("why", "why"), ("PM without / with filter, deg", None), ("x: eq. (30), %", "eq30_percent"),
              ("x: time domain, %", "time_domain_percent"), ("x: on the FMU, %", "fmu_percent"),
              ("build-up 1/(rho w0), s", "build_up_s"), ("scan window", "window"), ("verdict", "verdict")]
    for label, key in fields:
        vals = []
        for name, row in cols.items():
            if label.startswith("alpha IPOPT"):
                v = " / ".join(cell(row.get(k)) for k in ("alpha_ipopt", "alpha_cccp", "alpha_global")) \
                    if name in names else ""
            elif label.startswith("PM"):
                v = f"{cell(row.get('pm_without_deg'))} / {cell(row.get('pm_with_deg'))}" if name in names else ""
            else:
                v = cell(row.get(key))
            vals.append(str(v).replace("|", "/"))
        lines.append(f"| {label} | " + " | ".join(vals) + " |")
    return ("# The two regimes side by side (x axis)\n\n"
            "`paper`: studies/paper.toml (the stage as shipped); `paper_regime`: studies/paper_regime.toml "
            "(a calibration of our plant to the paper's situation: its header says what is changed).\n\n"
            + "\n".join(lines) + "\n")


def run_both(out_dir, reduced: bool = False, progress: bool = False, overwrite: bool = False, log=print,
             report: bool = True) -> dict:
    """Run both regimes (:data:`REGIMES`) into ``out_dir/<name>`` and write ``out_dir/regimes.md``.

    Parameters
    ----------
    out_dir : path
        The parent folder.
    reduced : bool
        :func:`reduced_config` for both (for tests).
    progress : bool
        Progress bars.
    overwrite : bool
        Replace results of another configuration.
    log : callable
        Receives the stages' messages.
    report : bool
        Write each study's report.

    Returns
    -------
    dict
        ``rows`` (name -> :func:`regime_row`), ``paper`` (:data:`PAPER_ROW`), ``markdown`` and
        ``path`` (the table's file), ``runs`` (name -> :func:`run`'s result).
    """
    out_dir = Path(out_dir)
    runs = {name: run(out_dir / name, reduced=reduced, progress=progress, overwrite=overwrite, log=log,
                      config_path=path, report=report) for name, path in REGIMES.items()}
    rows = {name: regime_row(out) for name, out in runs.items()}
    md = side_by_side_markdown(rows)
    path = atomic_write_text(out_dir / "regimes.md", md)
    return {"rows": rows, "paper": PAPER_ROW, "markdown": md, "path": str(path), "runs": runs}


#: The keys of a study file that set the regime (the scan's bins against the grid, the disturbance,
#: the mapping); :func:`save_regime_rows` records them beside the rows.
REGIME_KEYS = {"plant": ("parameters",), "scan": ("velocity_m_s", "constant_velocity_s", "settle_s"),
               "grid": ("n", "f_min_hz", "f_max_hz"), "disturbance": ("lines", "noise"),
               "design": ("spectrum_mapping", "spectrum_window", "spectrum_detrend", "free_frequency",
                          "frequency_band_percent", "gain_margin_db", "phase_margin_deg")}


def regime_keys(config: dict) -> dict:
    """The :data:`REGIME_KEYS` of a validated configuration (as JSON-ready values).

    Parameters
    ----------
    config : dict
        A validated study configuration (:func:`casapeak.config.load_config`).
    """
    return json.loads(json.dumps({sec: {k: getattr(getattr(config, sec), k) for k in keys} for sec, keys in REGIME_KEYS.items()},
                                 default=lambda o: o.__dict__ if hasattr(o, "__dict__") else str(o)))


def save_regime_rows(folder, out_dir, config_path=REGIME_CONFIG, axis: str = "x") -> Path:
    """A slim copy of a study's design rows for one axis (what
    :func:`casapeak.design.export.axis_problem_from_export` reads: the loop without filter, the
    interaction index, ``|d|``, the filters, the settings, the margin circle) into ``out_dir``, with
    the :func:`regime_keys` of the study file it came from: a test re-solves the regime from it in
    milliseconds and sees when the study file moved away from the rows.

    Parameters
    ----------
    folder : path
        A results folder of ``config_path``.
    out_dir : path
        Where ``design.json`` and ``design_data.npz`` go.
    config_path : path
        The study file the results came from.
    axis : str
        The axis.
    """
    from casapeak.atomic import atomic_save_npz
    from casapeak.design.export import load_design

    doc, arrays = load_design(Path(folder) / "design_export")
    k = [a["axis"] for a in doc["axes"]].index(axis)
    entry = doc["axes"][k]
    keep = {"omega_rad_s": arrays["omega_rad_s"], "disturbance_abs": arrays["disturbance_abs"][k:k + 1]}
    for v in range(len(entry["variants"])):
        for key in (f"{axis}_loop{v}_re", f"{axis}_loop{v}_im", f"{axis}_lambda{v}"):
            keep[key] = arrays[key]
    slim = {"format": doc["format"], "format_version": doc["format_version"], "settings": doc["settings"],
            "sigma": doc["sigma"], "r_m": doc["r_m"],
            "axes": [{"axis": axis, "filters": entry["filters"], "variants": entry["variants"],
                      "chosen": entry["chosen"]}],
            "regime_keys": regime_keys(load_config(config_path)), "source": Path(config_path).name}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(out_dir / "design_data.npz", **keep)
    return atomic_write_text(out_dir / "design.json", json.dumps(slim, indent=1))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/paper", help="results folder")
    parser.add_argument("--reduced", action="store_true", help="smaller grid and shorter scan (quick look)")
    parser.add_argument("--overwrite", action="store_true", help="replace results of another configuration")
    parser.add_argument("--save-rows", metavar="DIR", help="with --both: also save the regime's design rows "
                                                          "into DIR (the test data tests/data/paper_regime_x)")
    parser.add_argument("--both", action="store_true", help="both regimes side by side (OUT/paper, OUT/paper_regime, "
                                                            "OUT/regimes.md)")
    args = parser.parse_args(argv)
    if args.both:
        both = run_both(args.out, reduced=args.reduced, progress=True, overwrite=args.overwrite)
        print(both["markdown"])
        if args.save_rows:
            print(save_regime_rows(Path(args.out) / "paper_regime", args.save_rows))
        return 0
    out = run(args.out, reduced=args.reduced, progress=True, overwrite=args.overwrite)
    print(out["summary"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
