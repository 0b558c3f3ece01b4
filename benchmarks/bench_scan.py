"""Benchmark: the closed-loop 6-DOF scan at 10 kHz against fmpy's simulate_fmu, and a full 6x6 identification.

Run from the repo root::

    python benchmarks/bench_scan.py            # scan + fmpy baselines + full identification
    python benchmarks/bench_scan.py --quick    # scan + baselines only

Prints simulated seconds per wall-clock second of

1. ``casapeak.scan.run_scan``: the closed loop (6 discrete controllers, 1-sample delay, ZOH) over
   the nonlinear stage FMU, own RK4 at one step per 100 us sample;
2. ``fmpy.simulate_fmu`` on the same FMU and horizon, open loop, driven by the command record of
   run 1 as an input table (fmpy cannot run the controllers between its steps): Euler at the
   same 100 us step and output interval, and CVode with a 100 us output interval;

their ratio, measured in the same process; then the wall time of a full 6x6 identification
(1-500 Hz at 1 Hz, 1 transient + 3 measured periods per input) and its agreement with the
linear model (diagonal, 1-300 Hz and 1-500 Hz).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"


def _fmpy_baseline(res, solver: str) -> float:
    """Wall time of fmpy.simulate_fmu over the scan's horizon, open loop with the scan's commands."""
    import fmpy

    names = ["F_x", "F_y", "T_z", "F_z", "T_x", "T_y"]
    quiet = ["floor_acc_x", "floor_acc_y", "floor_acc_z", "d_F_x", "d_F_y", "d_F_z"]   # zero (noise is not the point)
    dtype = [("time", np.float64)] + [(n, np.float64) for n in names + quiet]
    table = np.zeros(res.t_s.size, dtype=dtype)
    table["time"] = res.t_s
    for i, n in enumerate(names):
        # command computed at sample k acts from k + 1 (the loop's delay)
        table[n] = np.concatenate([[0.0], res.command_force[i, :-1]])
    h = 1.0 / res.sample_rate_hz
    kwargs = dict(fmi_type="ModelExchange", start_time=0.0, stop_time=float(res.t_s[-1]), input=table,
                  output=["x", "y", "theta_z", "z", "theta_x", "theta_y"], output_interval=h,
                  start_values={"pos_x": float(res.reference[0, 0])}, solver=solver)
    if solver == "Euler":
        kwargs["step_size"] = h
    t0 = time.perf_counter()
    fmpy.simulate_fmu(str(STAGE_FMU), **kwargs)
    return time.perf_counter() - t0


def run(quick: bool = False) -> dict:
    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import ScanSetpoint, compare_frd, identify_frd, run_scan, sampled_plant_frd
    from fmus.stage_model import linear_model

    ctrl = default_stage_controllers()
    out = {}
    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.3, accel_m_s2=5.0, start_m=-0.15)
    t0 = time.perf_counter()
    res = run_scan(STAGE_FMU, ctrl, sp, seed=0, progress=False)
    total = time.perf_counter() - t0
    sim_s = res.metadata["simulated_s"]
    out["scan"] = {"simulated_s": sim_s, "loop_wall_s": res.metadata["wall_s"], "total_wall_s": total,
                   "realtime_loop": sim_s / res.metadata["wall_s"], "realtime_total": sim_s / total,
                   "p2p": res.peak_to_peak()}
    for solver in ("Euler", "CVode"):
        wall = _fmpy_baseline(res, solver)
        out[f"fmpy_{solver}"] = {"wall_s": wall, "realtime": sim_s / wall,
                                 "ratio_scan_over_fmpy": (sim_s / total) / (sim_s / wall)}
    if not quick:
        t0 = time.perf_counter()
        ident = identify_frd(STAGE_FMU, ctrl, band_hz=(1.0, 500.0), resolution_hz=1.0, periods=3,
                             transient_periods=1, seed=0, progress=False)
        wall = time.perf_counter() - t0
        lm = linear_model()
        ref = sampled_plant_frd(lm["A"], lm["B"][:, :6], lm["C"], lm["D"][:, :6], ident.frd.omega, 10_000.0, 1,
                                inputs=lm["inputs"][:6], outputs=lm["outputs"])
        agreement = {}
        for band in ((1.0, 300.0), (1.0, 500.0)):
            cmp = compare_frd(ident.frd, ref, band)
            off = {k: v for k, v in cmp.items() if lm["outputs"].index(k[0]) != lm["inputs"].index(k[1])}
            worst = sorted(off.items(), key=lambda kv: -kv[1]["max_error_rel_diagonal"])[:5]
            f = ident.frd.freq_hz
            sel = (f >= band[0]) & (f <= band[1])
            worst_at = []
            for (o, i), v in worst:
                io, ii = lm["outputs"].index(o), lm["inputs"].index(i)
                rel = (np.abs(ident.frd.response[io, ii, sel] - ref.response[io, ii, sel])
                       / np.abs(ref.response[ii, ii, sel]))
                k = int(np.argmax(rel))
                worst_at.append((o, i, float(rel[k]), float(f[sel][k]),
                                 float(ident.noise_std[io, ii, sel][k] / np.abs(ref.response[ii, ii, sel][k]))))
            agreement[band] = {
                "diagonal": {o: cmp[(o, i)] for o, i in zip(lm["outputs"], lm["inputs"][:6])},
                "offdiag_max_error_rel_diagonal": max(v["max_error_rel_diagonal"] for v in off.values()),
                "offdiag_worst": worst_at,
            }
        out["identification"] = {"wall_s": wall, "simulated_s": ident.metadata["simulated_s"],
                                 "loop_wall_s": ident.metadata["wall_s"], "agreement": agreement,
                                 "max_relative_noise_diag": [float(ident.relative_noise[k, k].max())
                                                             for k in range(6)]}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the full identification")
    r = run(quick=parser.parse_args().quick)
    s = r["scan"]
    print(f"6-DOF scan, 10 kHz, {s['simulated_s']:.3f} s simulated:")
    print(f"  casapeak run_scan : loop {s['loop_wall_s']:.3f} s wall ({s['realtime_loop']:.2f}x real time), "
          f"incl. set-up {s['total_wall_s']:.3f} s ({s['realtime_total']:.2f}x)")
    for solver in ("Euler", "CVode"):
        b = r[f"fmpy_{solver}"]
        print(f"  fmpy simulate_fmu ({solver:5s}, open loop, same horizon): {b['wall_s']:.3f} s wall "
              f"({b['realtime']:.2f}x real time); casapeak / fmpy = {b['ratio_scan_over_fmpy']:.2f}")
    print("  p2p error in the constant-velocity window: "
          + ", ".join(f"{a} {v:.3g}" for a, v in s["p2p"].items()))
    if "identification" in r:
        i = r["identification"]
        print(f"full 6x6 identification (1-500 Hz, 1 Hz bins, 1+3 periods x 6 inputs, {i['simulated_s']:.0f} s "
              f"simulated): {i['wall_s']:.2f} s wall (loop {i['loop_wall_s']:.2f} s)")
        for band, a in i["agreement"].items():
            print(f"  agreement with the linear model (ZOH + 1-sample delay), {band[0]:g}-{band[1]:g} Hz:")
            for o, e in a["diagonal"].items():
                print(f"    {o:8s}: |mag| {100 * e['max_mag_error']:.3f} % (at {e['worst_mag_hz']:.0f} Hz), "
                      f"phase {e['max_phase_error_deg']:.3f} deg (at {e['worst_phase_hz']:.0f} Hz), "
                      f"first over 1 %/1 deg: {e['first_over_tol_hz']}")
            print(f"    off-diagonal: max |P_ij - ref_ij| / |ref_jj| = {a['offdiag_max_error_rel_diagonal']:.2e}; worst:")
            for o, i_, rel, fw, sig in a["offdiag_worst"]:
                print(f"      {o:8s} <- {i_:4s}: {rel:.2e} at {fw:.0f} Hz (its noise estimate there: {sig:.2e})")
        print("  max relative noise (diag): " + ", ".join(f"{v:.1e}" for v in i["max_relative_noise_diag"]))


if __name__ == "__main__":
    main()
