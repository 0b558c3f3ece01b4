"""Wall time of the design on the stage's x axis with the paper's settings, in one run.

Compared, on the same problem and the same algorithm (bisection on alpha, CCCP from the best
known point, exact feasibility on the full grid):

- IPOPT (casadi nlpsol, built once) from the paper's start;
- the CCCP bisection with the cvxpy problem compiled once (real Parameters, DPP, row slots);
- a straightforward cvxpy loop that rebuilds the CCCP problem at every iteration, with complex
  expressions and all rows of the grid (what one writes first);
- the whole design: dense scan + both solvers + cross-check (``design_axis``);
- the exact maximum (``exact_maximum``) as the design runs it, screened by an upper bound from the
  binding rows, against the same search evaluating every point in full (``sample_floor=0``).

Run from the repository root: ``python benchmarks/bench_design.py [--repeat 5]``.
``--harmonics 2`` designs two filters (f0 and 2 f0, both fixed) instead of the paper's one.
Plant: ``fmus/stage_model.linear_model()`` (the FMU's source) with ``default_stage_controllers()``;
disturbance: a smooth floor plus a line at 6.67 Hz; ``--scan`` takes it from a constant-velocity
scan of ``fmus/stage6dof.fmu`` instead (eq. 15), ``--disturbance file.npz`` from a file holding
``disturbance_abs`` (n_freq,) for x on the paper grid.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cvxpy as cp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from casapeak.controllers import default_stage_controllers  # noqa: E402
from casapeak.design import (CCCPSolver, DesignProblem, NLPSolver, design_axis, exact_maximum,  # noqa: E402
                             harmonic_filters)
from casapeak.frd import FRD, paper_grid_rad_s  # noqa: E402
from casapeak.loop import LOOP_DELAY_S  # noqa: E402


class NaiveCCCP(CCCPSolver):
    """The same CCCP and bisection, but each step builds a new cvxpy problem over all rows with
    complex constants (re-canonicalised and re-compiled every time)."""

    def __init__(self, problem):
        super().__init__(problem)

    def step(self, q_prev, block, alpha, nref, max_rounds=1):
        ap = self.problem
        cols = np.array([3 * block, 3 * block + 1])
        lo, hi = ap.q_bounds()
        U, V, JU, JV = ap.uv_jac(q_prev)
        W = ap.row_weights(alpha)
        x = cp.Variable(2)
        t = cp.Variable()
        xb = q_prev[cols]
        Ux = (U - JU[:, cols] @ xb) + JU[:, cols] @ x          # complex affine in x
        Vlin_coef = np.conj(V / np.abs(V))
        Vx = (V - JV[:, cols] @ xb) + JV[:, cols] @ x
        lin = cp.real(cp.multiply(Vlin_coef, Vx))
        s, d = ap.stability_rows, ap.sensitivity_rows
        cons = [cp.multiply(W[s], cp.abs(Ux[s])) - lin[s] <= 0,
                cp.multiply(W[d] / nref[d], cp.abs(Ux[d])) - cp.multiply(1 / nref[d], lin[d]) <= t,
                x >= lo[cols], x <= hi[cols], t >= -1]
        prob = cp.Problem(cp.Minimize(t), cons)
        t0 = time.perf_counter()
        prob.solve(solver=self.solver_name)
        self.solve_time_s += time.perf_counter() - t0
        self.n_solves += 1
        rec = {"rounds": 1, "backtracks": 0, "status": prob.status}
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            rec.update(q=q_prev, t=np.nan, accepted=False)
            return rec
        q_new = q_prev.copy()
        q_new[cols] = np.clip(x.value, lo[cols], hi[cols])
        U1, V1 = ap.uv(q_new)
        lam = 1.0
        while np.any((W * np.abs(U1) - np.abs(V1))[s] > 0) and lam > 1e-9:
            lam *= 0.5
            rec["backtracks"] += 1
            q_new = q_prev + lam * (q_new - q_prev)
            U1, V1 = ap.uv(q_new)
        ex = W * np.abs(U1) - np.abs(V1)
        merit = float(np.max(ex[d] / nref[d]))
        rec.update(q=q_new, t=float(t.value), merit=merit, accepted=True, inner_ok=True,
                   max_stab_ratio=float(np.max(W[s] * np.abs(U1[s]) / np.abs(V1[s]))),
                   max_sens_ratio=float(np.max(W[d] * np.abs(U1[d]) / np.abs(V1[d]))))
        return rec


def stage_problem(disturbance=None, scan=False, harmonics=1) -> DesignProblem:
    from fmus.stage_model import linear_model

    w = paper_grid_rad_s()
    lm = linear_model()
    P = FRD.from_state_space(lm["A"], lm["B"][:, :6], lm["C"], lm["D"][:, :6], w, inputs=lm["inputs"][:6],
                             outputs=lm["outputs"], input_delay_s=LOOP_DELAY_S)
    cs = default_stage_controllers()
    C = cs.frd(w)
    f = w / 2 / np.pi
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.exp(-0.5 * ((f - 6.67) / 0.3) ** 2)
    f0 = 6.67
    if disturbance is not None:
        d = np.load(disturbance)["disturbance_abs"]
    if scan:   # the constant-velocity scan of the FMU (casapeak.scan) and eq. (15)
        from casapeak.scan import ScanSetpoint, run_scan
        from casapeak.spectrum import disturbance_spectrum, error_spectrum, peak_frequency_hz

        res = run_scan(str(Path(__file__).resolve().parents[1] / "fmus" / "stage6dof.fmu"), cs,
                       ScanSetpoint(start_m=-0.15), progress=False)
        sp = error_spectrum(res.t_s, res.error, t_window_s=res.constant_velocity_window, axes=lm["outputs"])
        f0 = peak_frequency_hz(sp, "x")
        d = disturbance_spectrum(sp, (P @ C).sensitivity()).abs[0]
        print(f"scan: window {res.constant_velocity_window} s, bins {sp.freq_hz[1]:.3g} Hz apart, "
              f"peak of e_x at {f0:.4g} Hz")
        stage_problem.scan_result = res
    return DesignProblem(P, C, np.vstack([d] * 6), {"x": harmonic_filters(f0, harmonics)})


def timed(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), out


def main(argv=None):
    ap_ = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap_.add_argument("--repeat", type=int, default=5)
    ap_.add_argument("--disturbance", default=None)
    ap_.add_argument("--scan", action="store_true", help="|d| from a scan of fmus/stage6dof.fmu (casapeak.scan)")
    ap_.add_argument("--harmonics", type=int, default=1, help="filters at k f0, k = 1..N (default 1: the paper)")
    args = ap_.parse_args(argv)
    prob = stage_problem(args.disturbance, args.scan, args.harmonics)
    ap = prob.axis("x")
    t0 = time.perf_counter()
    nlp, cccp = NLPSolver(ap), CCCPSolver(ap)
    build = time.perf_counter() - t0
    naive = NaiveCCCP(ap)
    nlp.solve(), cccp.solve()                                   # warm-up (imports, first compile)
    t_nlp, t_nlp_min, s_nlp = timed(lambda: nlp.solve(), args.repeat)
    t_cccp, t_cccp_min, s_cccp = timed(lambda: cccp.solve(), args.repeat)
    t_naive, t_naive_min, s_naive = timed(lambda: naive.solve(), max(1, args.repeat // 2))
    # the naive loop runs the same iterations: the ratio compares implementations, not algorithms
    t_all, t_all_min, res = timed(lambda: design_axis(ap, nlp_solver=nlp, cccp_solver=cccp), args.repeat)
    print(f"stage x axis, {ap.n_rows} constraint rows, grid {ap.omega.size} points, paper settings")
    print(f"build (NLP + cvxpy problem, once): {build * 1e3:8.1f} ms")
    print(f"IPOPT                      median {t_nlp * 1e3:8.1f} ms (min {t_nlp_min * 1e3:.1f})  alpha {s_nlp.alpha:.6g}"
          f"  rho {s_nlp.params[0]['rho']:.4g}")
    print(f"CCCP bisection (compiled)  median {t_cccp * 1e3:8.1f} ms (min {t_cccp_min * 1e3:.1f})  alpha {s_cccp.alpha:.6g}"
          f"  rho {s_cccp.params[0]['rho']:.4g}  ({s_cccp.stats['n_conic_solves']} conic solves)")
    print(f"CCCP naive (rebuild/iter)  median {t_naive * 1e3:8.1f} ms (min {t_naive_min * 1e3:.1f})  alpha {s_naive.alpha:.6g}"
          f"  ({s_naive.stats['n_conic_solves']} conic solves)")
    print(f"design_axis (scan + both + cross-check) median {t_all * 1e3:8.1f} ms (min {t_all_min * 1e3:.1f}); "
          f"parts: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in res.timings_s.items()))
    # the exact maximum as the design runs it (screened by the row bound) against the same search
    # evaluating every point in full (sample_floor = 0): same answer, the ratio is the screening's gain
    t_ex, t_ex_min, ex = timed(lambda: exact_maximum(ap), args.repeat)
    t_full, t_full_min, full = timed(lambda: exact_maximum(ap, sample_floor=0.0), max(1, args.repeat // 2))
    for name, (t_med, t_min, o) in (("screened", (t_ex, t_ex_min, ex)), ("every point", (t_full, t_full_min, full))):
        print(f"exact maximum ({name:11s}) median {t_med * 1e3:7.1f} ms (min {t_min * 1e3:.1f})  alpha "
              f"{o.alpha:.9g}  ({o.n_evaluations} points in full)")
    print(f"ratio naive / compiled CCCP: {t_naive / t_cccp:.1f}x (goal >= 4x)")
    print(f"ratio exact maximum every point / screened: {t_full / t_ex:.1f}x "
          f"(same alpha: {ex.alpha == full.alpha})")
    print(f"both solvers + cross-check: {t_all:.3f} s (goal < 0.3 s)")
    print(res.summary())
    for n in res.notes:
        print("  note:", n)
    scan_res = getattr(stage_problem, "scan_result", None)
    if scan_res is not None:   # Table 1 by eq. (30) and in time, on the scan's records
        from casapeak.evaluate import evaluate_design, peak_filters_from_params
        from fmus.stage_model import linear_model

        t0 = time.perf_counter()
        ev = evaluate_design(scan_res.t_s, scan_res.error, scan_res.constant_velocity_window, linear_model(),
                             default_stage_controllers(), peak_filters_from_params({"x": res.chosen["params"]}))
        print(ev.format())
        print(f"evaluation (eq. 30 + time domain + poles): {time.perf_counter() - t0:.2f} s")
    return {"ipopt_s": t_nlp, "cccp_s": t_cccp, "naive_s": t_naive, "design_s": t_all,
            "ratio_naive_cccp": t_naive / t_cccp, "exact_s": t_ex, "exact_full_s": t_full,
            "ratio_exact_full_screened": t_full / t_ex}


if __name__ == "__main__":
    main()
