"""Every performance goal of the paper study in one run: before (the baseline path) and after.

Run from the repository root::

    python benchmarks/bench_all.py                 # everything (two main jobs: ~1-2 min quiet)
    python benchmarks/bench_all.py --skip-main     # without the two whole-process main jobs

Rows (each measured here, in this run, with the load average at the time beside it):

1. main job: ``casapeak design studies/paper.toml --out TMP`` as a subprocess, the FMU isolated
   as by default, report included. Before: ``CASAPEAK_SAMPLE_LOOP=ctypes`` (the Python sample
   loop), ``CASAPEAK_WORKER_PER_STAGE=1`` (a worker started for each FMU stage) and
   ``CASAPEAK_NO_BACKGROUND=1`` (the design's and report's imports not overlapped with the
   FMU stages), ``CASAPEAK_REPORT_CLASSIC=1`` with ``CASAPEAK_REPORT_WORKERS=1`` (the figures drawn
   as before: constrained layout, matplotlib's ticks, one process); after: the defaults. Goal <= 6 s.
2. 6x6 identification (the paper study's settings: 1-500 Hz, 1 Hz bins, 1 + 4 periods, seed 1),
   in-process, engine 'ctypes' against the default. Goal <= 1.5 s.
3. the closed-loop scan loop (0.2 m/s over 0.3 m, 10 kHz, 1.68 s simulated), simulated seconds
   per wall second of the loop, engines 'ctypes', 'casadi' and 'c'; and against fmpy's
   ``simulate_fmu`` (Euler at the same 100 us step, open loop with the scan's commands, the same
   FMU and horizon) both for the loop alone and for the whole ``run_scan`` call. Goals >= 30x
   real time, >= 3x fmpy. Also both engines on the stage FMU built without ``-O2`` (as it was
   shipped before ``fmus/build_stage.py`` passed it), rebuilt here into a temporary folder.
4. report: every figure drawn the former way (constrained layout, matplotlib's ticks, serial)
   against the default drawing, and a re-made report from unchanged stage files (cached by the
   stage hashes), on a copy of the after-run's folder. Goal <= 1 s, not rebuilt.
5. design stage: the main jobs' ``design`` stage wall time (both solvers, cross-check, global
   check, export). Goal <= 0.15 s.
6. FRD of the 6x6 stage on 1000 points against python-control (``bench_frd.py``). Goal >= 20x,
   max relative difference <= 1e-9.
"""

from __future__ import annotations

import os

# Small matrices: BLAS threads only add contention on a shared 2-core machine (as bench_frd.py);
# set before numpy loads, for both sides of every comparison here; the main jobs get the
# caller's own setting.
_CALLER_BLAS_THREADS = os.environ.get("OPENBLAS_NUM_THREADS")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"
BASELINE_ENV = {"CASAPEAK_SAMPLE_LOOP": "ctypes", "CASAPEAK_WORKER_PER_STAGE": "1",
                "CASAPEAK_NO_BACKGROUND": "1", "CASAPEAK_REPORT_CLASSIC": "1", "CASAPEAK_REPORT_WORKERS": "1"}


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f}/{five:.1f}"


def main_job(out: Path, baseline: bool) -> dict:
    """Wall time of the whole process and its stages' wall times."""
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("OPENBLAS_NUM_THREADS", None)
    if _CALLER_BLAS_THREADS is not None:
        env["OPENBLAS_NUM_THREADS"] = _CALLER_BLAS_THREADS
    env.pop("CASAPEAK_SAMPLE_LOOP", None)
    env.pop("CASAPEAK_WORKER_PER_STAGE", None)
    for name in ("CASAPEAK_NO_BACKGROUND", "CASAPEAK_REPORT_CLASSIC", "CASAPEAK_REPORT_WORKERS"):
        env.pop(name, None)
    if baseline:
        env.update(BASELINE_ENV)
    casapeak = Path(sys.executable).with_name("casapeak")
    cmd = [str(casapeak) if casapeak.exists() else sys.executable, *([] if casapeak.exists() else
                                                                    ["-m", "casapeak.cli"]),
           "design", str(ROOT / "studies" / "paper.toml"), "--out", str(out)]
    before = load()
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    stages = {}
    for line in done.stdout.splitlines() + done.stderr.splitlines():
        m = re.match(r"\[(\w+)\] done in ([0-9.]+) s", line)
        if m:
            stages[m.group(1)] = float(m.group(2))
    engine = json.loads((out / "scan.json").read_text())
    engine = engine.get("metadata", engine)
    return {"wall_s": wall, "stages": stages, "load": f"{before} -> {load()}",
            "engine": _find(engine, "engine")}


def _find(tree, key):
    if isinstance(tree, dict):
        if key in tree:
            return tree[key]
        for v in tree.values():
            hit = _find(v, key)
            if hit is not None:
                return hit
    return None


def identification(engine: str) -> dict:
    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import identify_frd

    ctrl = default_stage_controllers()
    before = load()
    t0 = time.perf_counter()
    res = identify_frd(STAGE_FMU, ctrl, band_hz=(1.0, 500.0), resolution_hz=1.0, periods=4, transient_periods=1,
                       seed=1, progress=False, engine=engine)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "loop_s": res.metadata["wall_s"], "setup_s": res.metadata["setup_s"],
            "simulated_s": res.metadata["simulated_s"], "frd": res.frd.response, "load": before,
            "engine": res.metadata["engine"]["engine"]}


def unoptimised_stage_fmu(folder: Path) -> Path:
    """The stage FMU as it was built before ``-O2`` (casadi's shell compiler's default flags)."""
    from fmus import build_stage

    kept = build_stage.COMPILER_OPTIONS
    build_stage.COMPILER_OPTIONS = {}
    try:
        return build_stage.build(folder / "stage6dof.fmu")
    finally:
        build_stage.COMPILER_OPTIONS = kept


def scan(engine: str, fmu: Path = STAGE_FMU) -> dict:
    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import ScanSetpoint, run_scan

    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.3, accel_m_s2=5.0, start_m=-0.15)
    before = load()
    t0 = time.perf_counter()
    res = run_scan(fmu, default_stage_controllers(), sp, seed=0, progress=False, engine=engine)
    total = time.perf_counter() - t0
    m = res.metadata
    return {"loop_s": m["wall_s"], "total_s": total, "simulated_s": m["simulated_s"], "result": res,
            "load": before, "engine": m["engine"]["engine"]}


def report_times(folder: Path) -> dict:
    from casapeak.report.figure_layout import classic_drawing
    from casapeak.report.study_report import study_report

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(folder, run)

        def drawn(classic: bool) -> float:
            shutil.rmtree(run / "figures", ignore_errors=True)
            t0 = time.perf_counter()
            with classic_drawing() if classic else contextlib.nullcontext():
                study_report(run)
            return time.perf_counter() - t0

        before = load()
        classic = drawn(classic=True)
        fast = drawn(classic=False)
        t0 = time.perf_counter()
        study_report(run)
        cached = time.perf_counter() - t0
    return {"classic_s": classic, "drawn_s": fast, "cached_s": cached, "load": before}


def np_equal(a, b) -> bool:
    import numpy as np

    return bool(np.array_equal(a, b))


def rel_diff(a, b) -> float:
    import numpy as np

    scale = np.ptp(b, axis=-1, keepdims=True) if np.isrealobj(b) else np.abs(b)
    return float(np.max(np.abs(a - b) / np.where(scale > 0, scale, 1.0)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-main", action="store_true", help="skip the two whole-process main jobs")
    args = parser.parse_args(argv)
    rows = []

    def row(goal, before, after, ratio, met, note):
        rows.append((goal, before, after, ratio, met, note))

    print(f"casapeak bench_all, {time.strftime('%Y-%m-%d %H:%M:%S')}, {os.cpu_count()} CPUs, {load()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        after_folder = None
        if not args.skip_main:
            base = main_job(Path(tmp) / "before", baseline=True)
            print(f"  main job before: {base['wall_s']:.2f} s ({base['load']}) stages {base['stages']}", flush=True)
            new = main_job(Path(tmp) / "after", baseline=False)
            print(f"  main job after:  {new['wall_s']:.2f} s ({new['load']}) stages {new['stages']}", flush=True)
            after_folder = Path(tmp) / "after"
            row("main job <= 6 s (isolated, report incl.)", f"{base['wall_s']:.2f} s", f"{new['wall_s']:.2f} s",
                base["wall_s"] / new["wall_s"], new["wall_s"] <= 6.0, f"{base['load']} | {new['load']}")
            for stage in ("plant", "scan", "identification", "verification", "design", "report"):
                b, a = base["stages"].get(stage), new["stages"].get(stage)
                if b is not None and a is not None:
                    goal = "  design stage <= 0.15 s" if stage == "design" else f"  stage {stage}"
                    row(goal, f"{b:.2f} s", f"{a:.2f} s", b / a,
                        (a <= 0.15) if stage == "design" else None, "from the main jobs' logs")

        ident_b = identification("ctypes")
        ident_a = identification(None)
        print(f"  identification: {ident_b['wall_s']:.2f} s -> {ident_a['wall_s']:.2f} s", flush=True)
        row("6x6 identification <= 1.5 s", f"{ident_b['wall_s']:.2f} s", f"{ident_a['wall_s']:.2f} s",
            ident_b["wall_s"] / ident_a["wall_s"], ident_a["wall_s"] <= 1.5,
            f"{ident_b['load']} | {ident_a['load']}; loop {ident_b['loop_s']:.2f} -> {ident_a['loop_s']:.2f} s, "
            f"set-up {ident_a['setup_s']:.2f} s, {ident_a['simulated_s']:.0f} s simulated, engine "
            f"{ident_a['engine']}; FRD max |diff|/|P| {rel_diff(ident_a['frd'], ident_b['frd']):.1e}")

        scans = {e: scan(e) for e in ("ctypes", "casadi", "c")}
        o0 = Path(tmp) / "unoptimised"
        o0.mkdir()
        scans["ctypes O0"] = scan("ctypes", unoptimised_stage_fmu(o0))
        scans["c O0"] = scan("c", o0 / "stage6dof.fmu")
        from bench_scan import _fmpy_baseline

        t_fmpy = _fmpy_baseline(scans["ctypes"]["result"], "Euler")
        fmpy_load = load()
        sim_s = scans["ctypes"]["simulated_s"]
        b, a = scans["ctypes"], scans["c"]
        rt_b, rt_a = sim_s / b["loop_s"], sim_s / a["loop_s"]
        diff = max(rel_diff(getattr(a["result"], f), getattr(b["result"], f)) for f in ("position", "error"))
        row("scan loop >= 30x real time (10 kHz)", f"{rt_b:.1f}x", f"{rt_a:.1f}x", rt_a / rt_b, rt_a >= 30.0,
            f"{b['load']} | {a['load']}; max |diff| / p2p {diff:.1e}")
        rt_cas = sim_s / scans["casadi"]["loop_s"]
        row("  scan loop, CasADi mapaccum engine", f"{rt_b:.1f}x", f"{rt_cas:.1f}x", rt_cas / rt_b, rt_cas >= 30.0,
            scans["casadi"]["load"])
        rt_o0, rt_o0c = sim_s / scans["ctypes O0"]["loop_s"], sim_s / scans["c O0"]["loop_s"]
        same = all(np_equal(getattr(scans["ctypes O0"]["result"], f), getattr(b["result"], f))
                   for f in ("position", "error", "command_force"))
        row("  scan loop, FMU without -O2 (as shipped before)", f"{rt_o0:.1f}x", f"{rt_o0c:.1f}x", rt_o0c / rt_o0,
            None, f"{scans['c O0']['load']}; before = ctypes, after = c; after (-O2, c) / before (no -O2, ctypes) "
                  f"= {rt_a / rt_o0:.1f}x; records of both binaries bit-identical: {same}")
        rt_fmpy = sim_s / t_fmpy
        row("scan loop >= 3x fmpy simulate_fmu", f"{rt_b / rt_fmpy:.2f}", f"{rt_a / rt_fmpy:.2f}", rt_a / rt_b,
            rt_a / rt_fmpy >= 3.0, f"fmpy Euler {t_fmpy:.3f} s ({rt_fmpy:.1f}x real time, {fmpy_load})")
        tot_b, tot_a = t_fmpy / b["total_s"], t_fmpy / a["total_s"]
        row("  whole run_scan call / fmpy", f"{tot_b:.2f}", f"{tot_a:.2f}", tot_a / tot_b, tot_a >= 3.0,
            f"run_scan {b['total_s']:.3f} -> {a['total_s']:.3f} s incl. set-up")

        if after_folder is not None:
            rep = report_times(after_folder)
            row("report <= 1 s (every figure drawn)", f"{rep['classic_s']:.2f} s", f"{rep['drawn_s']:.2f} s",
                rep["classic_s"] / rep["drawn_s"], rep["drawn_s"] <= 1.0, rep["load"])
            row("  report not rebuilt (same stage files)", f"{rep['drawn_s']:.2f} s drawn",
                f"{rep['cached_s']:.2f} s cached", rep["drawn_s"] / rep["cached_s"], rep["cached_s"] <= 1.0, rep["load"])

        import bench_frd

        frd = bench_frd.main(["--repeat", "10"])
        row("FRD >= 20x python-control, <= 1e-9", f"{frd['python_control_ms']:.2f} ms",
            f"{frd['casapeak_ms']:.2f} ms", frd["speedup"],
            frd["speedup"] >= 20 and frd["max_rel_difference"] <= 1e-9,
            f"{load()}; max rel diff {frd['max_rel_difference']:.1e}")

    print()
    print(f"{'goal':44s} {'before':>16s} {'after':>16s} {'ratio':>7s}  met   load / notes")
    for goal, before, after, ratio, met, note in rows:
        flag = "" if met is None else ("yes" if met else "NO")
        print(f"{goal:44s} {before:>16s} {after:>16s} {ratio:7.2f}  {flag:4s}  {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
