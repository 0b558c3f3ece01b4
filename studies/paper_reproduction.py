"""Study 1: the paper's x-axis case, end to end on the shipped stage FMU.

Linearised and identified FRD, the constant-velocity scan's error, the disturbance spectrum,
the design by IPOPT and by the CCCP with the paper's settings (1000-point grid, 4 dB / 20 deg,
rho_min = 1e-6, eta_max = 1e-9, start rho = 1e-6 / eta = 0, alpha in [1e5, 1e7], 1 %), eq. (30)
and the time-domain evaluation, and the report with the paper's Figs. 5-10 and Table 1.

Run: ``python -m studies.paper_reproduction --out results/paper`` (or ``casapeak design
studies/paper.toml``, the same study through the command line).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from casapeak.config import load_config
from casapeak.pipeline import run_study
from casapeak.report.document import PAPER_TABLE1

CONFIG = Path(__file__).with_name("paper.toml")

#: What the paper reports (section 4), for the comparison table.
PAPER = {"alpha": 941113.0, "rho": 0.0065, "eta": 0.0, "freq_hz": 6.67, "x_p2p_change_percent": -37.0}


def reduced_config(config):
    """A smaller version for tests: coarser grid, shorter scan, fewer identification periods (a
    derived StudyConfig; ``config`` is not changed)."""
    return config.with_values({"grid.n": 250, "scan.constant_velocity_s": 0.9, "identification.periods": 2})


def run(out_dir, reduced: bool = False, progress: bool = False, overwrite: bool = False, log=print) -> dict:
    """Run the study into ``out_dir``; return the numbers of the comparison with the paper.

    Returns
    -------
    dict with ``folder``, ``reports``, ``solvers`` (per solver alpha, rho, eta, status),
    ``agreement``, ``table1`` (per axis p2p without, with by eq. (30), with in time, % changes)
    and ``paper`` (the paper's numbers).
    """
    config = load_config(CONFIG)
    if reduced:
        config = reduced_config(config)
    config = config.with_values({"output.folder": str(Path(out_dir)), "output.progress": progress})
    result = run_study(config, overwrite=overwrite, log=log)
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/paper", help="results folder")
    parser.add_argument("--reduced", action="store_true", help="smaller grid and shorter scan (quick look)")
    parser.add_argument("--overwrite", action="store_true", help="replace results of another configuration")
    args = parser.parse_args(argv)
    out = run(args.out, reduced=args.reduced, progress=True, overwrite=args.overwrite)
    print(out["summary"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
