"""Study: does the start matter? Each solver from many starts against the global check's maximum.

The paper (section 5) leaves open the CCCP's dependence on its initial value. For each design
problem (a shipped config run by the pipeline, or a results folder's ``design_export``) this study
runs, from every start of :meth:`casapeak.design.problem.AxisProblem.start_points` (the paper's
start, the corners of the box (23), seeded random points in it):

- IPOPT from that start alone (:meth:`casapeak.design.nlp.NLPSolver.solve_from`, no multistart);
- the certified CCCP (:meth:`casapeak.design.cccp.CCCPSolver.solve`);
- the CCCP as the paper states it (``mode="paper"``);

and counts how often each reaches the global check's maximum
(:func:`casapeak.design.global_check.exact_maximum`, proved within 1 % where every ``w0`` is
fixed) within the tolerance, with the iterations and the wall time. A start that breaks (20)-(21)
cannot start the CCCP (it needs a feasible start) and is counted apart. A run that ends more than
the tolerance below the maximum is marked ``local`` in the table, whatever its solver's status says.

Outputs in ``out_dir``: ``initial_values.{md,csv,json}``.

Run: ``python -m studies.initial_values --out results/initial_values`` (the shipped configs
``studies/paper.toml`` and ``studies/paper_two_harmonics.toml``), ``--results FOLDER ...`` (existing
``casapeak design`` folders), ``--random N`` (default 8).
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.strict_json import dumps
from studies.tables import cell

#: The shipped configs of the default run.
SHIPPED = ("studies/paper.toml", "studies/paper_two_harmonics.toml")

#: The solvers compared.
SOLVERS = ("IPOPT", "CCCP (certified)", "CCCP (paper's procedure)")

SUMMARY_COLUMNS = ("problem", "solver", "alpha_global", "global_exact", "starts", "feasible_starts", "reached",
                   "reached_percent", "worst_ratio", "median_iterations", "median_time_s")


def _run_one(ap, solver: str, q0: np.ndarray, nlp, cccp) -> dict:
    """One solver from one start: alpha (certified; the paper mode: the alpha its feasible steps
    reached), iterations (IPOPT iterations; CCCP convex steps) and wall time."""
    from casapeak.exceptions import InfeasibleError, SolverError

    t0 = time.perf_counter()
    try:
        if solver == "IPOPT":
            rec = nlp.solve_from(q0)
            alpha = float(rec["alpha_certified"]) if rec["success"] and rec["stability_ok"] else 0.0
            out = {"alpha": alpha, "iterations": int(rec["iter_count"]), "status": rec["status"]}
        else:
            mode = "paper" if "paper" in solver else "certified"
            sol = cccp.solve(q_start=q0, mode=mode)
            steps = sum(1 for r in sol.iterates if int(r.get("iteration", 0)) >= 1)
            out = {"alpha": float(sol.alpha if mode == "paper" else sol.alpha_certified), "iterations": steps,
                   "status": sol.status}
    except (InfeasibleError, SolverError) as err:
        out = {"alpha": 0.0, "iterations": 0, "status": f"failed: {type(err).__name__}", "error": str(err)}
    out["time_s"] = time.perf_counter() - t0
    return out


def study_problem(name: str, ap, n_random: int = 8, seed: int = 0, tol: float = 0.01,
                  solvers: Sequence[str] = SOLVERS, global_kwargs: dict | None = None) -> dict:
    """Every solver from every start on one axis problem; returns ``{'runs': [...], 'summary': [...], 'optimum'}``.

    Parameters
    ----------
    name : str
        The problem's label in the tables.
    ap : AxisProblem
        The axis problem.
    n_random : int
        Random starts besides the paper's start and the corners.
    seed : int
        Their seed.
    tol : float
        Relative shortfall that still counts as reaching the maximum.
    solvers : sequence of str
        Which of :data:`SOLVERS`.
    global_kwargs : dict, optional
        Passed to :func:`casapeak.design.global_check.exact_maximum`.
    """
    from casapeak.design.cccp import CCCPSolver
    from casapeak.design.crosscheck import local_mark
    from casapeak.design.global_check import exact_maximum
    from casapeak.design.nlp import NLPSolver

    bad = [s for s in solvers if s not in SOLVERS]
    if bad:
        raise ValueError(f"unknown solvers {bad}; expected some of {SOLVERS}")
    opt = exact_maximum(ap, **(global_kwargs or {}))
    Q, labels = ap.start_points(n_random, seed)
    nlp = ap.solver("ipopt", NLPSolver)
    cccp = ap.solver("cccp", CCCPSolver)
    runs = []
    for q0, label in zip(Q, labels):
        feasible_start = bool(ap.alpha_star(q0)[1])
        for solver in solvers:
            if solver != "IPOPT" and not feasible_start:
                runs.append({"problem": name, "start": label, "solver": solver, "feasible_start": False,
                             "alpha": 0.0, "iterations": 0, "time_s": 0.0, "status": "start breaks (20)-(21)",
                             "ratio": 0.0, "reached": False, "mark": None})
                continue
            r = _run_one(ap, solver, q0, nlp, cccp)
            ratio = r["alpha"] / opt.alpha if opt.alpha > 0 else float("nan")
            runs.append({"problem": name, "start": label, "solver": solver, "feasible_start": feasible_start, **r,
                         "ratio": ratio, "reached": bool(ratio >= 1 - tol),
                         "mark": local_mark(r["alpha"], opt.alpha, tol)})
    summary = []
    for solver in solvers:
        rs = [r for r in runs if r["solver"] == solver]
        ok = [r for r in rs if r["feasible_start"] or solver == "IPOPT"]
        reached = [r for r in ok if r["reached"]]
        summary.append({"problem": name, "solver": solver, "alpha_global": float(opt.alpha),
                        "global_exact": bool(opt.exact), "starts": len(rs), "feasible_starts": len(ok),
                        "reached": len(reached), "reached_percent": 100.0 * len(reached) / len(ok) if ok else None,
                        "worst_ratio": min((r["ratio"] for r in ok), default=None),
                        "median_iterations": float(np.median([r["iterations"] for r in ok])) if ok else None,
                        "median_time_s": float(np.median([r["time_s"] for r in ok])) if ok else None})
    return {"runs": runs, "summary": summary, "optimum": opt.to_dict()}


def markdown_table(summary: Sequence[dict]) -> str:
    heads = {"alpha_global": "alpha (global check)", "global_exact": "proved exact", "feasible_starts": "usable starts",
             "reached": "reached the maximum", "reached_percent": "reached [%]", "worst_ratio": "worst alpha / maximum",
             "median_iterations": "median iterations", "median_time_s": "median time [s]"}
    cols = SUMMARY_COLUMNS
    lines = ["| " + " | ".join(heads.get(c, c) for c in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(r[c]) for c in cols) + " |" for r in summary]
    lines += ["", "A start reaches the maximum when its alpha is within 1 % of the global check's. Usable starts: "
              "for the CCCP only starts that meet (20)-(21) (it needs a feasible start); IPOPT takes every start. "
              "Iterations: IPOPT's iterations, the CCCP's convex steps over the whole bisection."]
    return "\n".join(lines) + "\n"


def _problems_from_configs(configs: Sequence[str], out: Path, log: Callable[[str], None]) -> list[tuple[str, object]]:
    from casapeak.config import load_config
    from casapeak.design.export import axis_problem_from_export
    from casapeak.pipeline import run_study

    found = []
    for path in configs:
        folder = out / "runs" / Path(path).stem
        cfg = load_config(path).with_values({"output": {"folder": str(folder), "progress": False}})
        run_study(cfg, overwrite=True, report=False,
                  stages=("plant", "controllers", "scan", "identification", "spectrum", "design"), log=log)
        found.append((Path(path).stem, axis_problem_from_export(folder / "design_export")))
    return found


def run(out_dir, configs: Sequence[str] = SHIPPED, results: Sequence[str] = (), n_random: int = 8, seed: int = 0,
        solvers: Sequence[str] = SOLVERS, global_kwargs: dict | None = None,
        log: Callable[[str], None] = print) -> dict:
    """The study over configs (run by the pipeline) and existing results folders.

    Parameters
    ----------
    out_dir : path
        Where the tables (and the configs' runs) go.
    configs : sequence of path
        Study configs to run up to the design stage.
    results : sequence of path
        ``casapeak design`` results folders (their ``design_export``).
    n_random, seed : int
        Random starts and their seed.
    solvers : sequence of str
        Which of :data:`SOLVERS`.
    global_kwargs : dict, optional
        Passed to the global check.
    log : callable
        Progress lines.
    """
    from casapeak.design.export import axis_problem_from_export

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    problems = _problems_from_configs(configs, out, lambda m: None) if configs else []
    problems += [(Path(r).name, axis_problem_from_export(Path(r) / "design_export")) for r in results]
    runs, summary = [], []
    for name, ap in problems:
        res = study_problem(name, ap, n_random, seed, solvers=solvers, global_kwargs=global_kwargs)
        runs += res["runs"]
        summary += res["summary"]
        for s in res["summary"]:
            log(f"[{name}] {s['solver']}: {s['reached']}/{s['feasible_starts']} starts reached "
                f"{s['alpha_global']:.6g}; median {cell(s['median_iterations'])} iterations, "
                f"{cell(s['median_time_s'])} s")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["problem", "start", "solver", "feasible_start", "alpha", "ratio", "reached",
                                        "mark", "status", "iterations", "time_s"], extrasaction="ignore",
                       lineterminator="\n")
    w.writeheader()
    for r in runs:
        w.writerow(r)
    files = {"markdown": Path(atomic_write_text(out / "initial_values.md", markdown_table(summary))),
             "csv": Path(atomic_write_text(out / "initial_values.csv", buf.getvalue())),
             "json": Path(atomic_write_text(out / "initial_values.json",
                                            dumps({"summary": summary, "runs": runs}, indent=2)))}
    return {"summary": summary, "runs": runs, "files": files, "wall_time_s": time.perf_counter() - t0}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.initial_values", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/initial_values", help="output folder (default: %(default)s)")
    ap.add_argument("--config", action="append", help="study config to run (repeatable; default the shipped ones)")
    ap.add_argument("--results", nargs="*", default=[], help="existing casapeak design results folders")
    ap.add_argument("--random", type=int, default=8, help="random starts per problem (default: %(default)s)")
    args = ap.parse_args(argv)
    from casapeak.exceptions import CasapeakError

    configs = args.config if args.config is not None else ([] if args.results else list(SHIPPED))
    try:
        res = run(args.out, configs=configs, results=args.results, n_random=args.random)
    except CasapeakError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(res["summary"]))
    print(f"tables: {', '.join(str(p) for p in res['files'].values())}; {res['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
