"""One measurement against the casapeak package on ``PYTHONPATH``, printed as one JSON line.

Run by :func:`_baseline.probe` with the working folder at the root of the tree measured (this
tree or the baseline's checkout), so that every path below is that tree's own. Only the public
interface both trees share is used. Probes:

- ``main OUT``: ``python -m casapeak.cli design studies/paper.toml --out OUT``, wall time of the
  whole process and each stage's time from its log;
- ``report FOLDER REPEAT``: the report of a copy of a complete results folder, every figure drawn
  (best of REPEAT) and re-made from unchanged stage files;
- ``identification``: the 6x6 identification at the paper study's settings;
- ``scan``: the closed-loop scan loop (0.2 m/s over 0.3 m at 10 kHz), simulated s per wall s.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: BLAS threads only add contention


def main_job(out: str) -> dict:
    cmd = [sys.executable, "-m", "casapeak.cli", "design", "studies/paper.toml", "--out", out]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    stages = {}
    for line in done.stdout.splitlines() + done.stderr.splitlines():
        m = re.match(r"\[(\w+)\] done in ([0-9.]+) s", line)
        if m:
            stages[m.group(1)] = float(m.group(2))
    return {"wall_s": wall, "stages": stages}


def report(folder: str, repeat: str) -> dict:
    from casapeak.report.study_report import study_report

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(folder, run)
        drawn = []
        for _ in range(int(repeat)):
            shutil.rmtree(run / "figures", ignore_errors=True)
            t0 = time.perf_counter()
            study_report(run)
            drawn.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        study_report(run)
        cached = time.perf_counter() - t0
    return {"drawn_s": min(drawn), "first_drawn_s": drawn[0], "cached_s": cached}


def identification() -> dict:
    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import identify_frd

    t0 = time.perf_counter()
    res = identify_frd("fmus/stage6dof.fmu", default_stage_controllers(), band_hz=(1.0, 500.0), resolution_hz=1.0,
                       periods=4, transient_periods=1, seed=1, progress=False)
    return {"wall_s": time.perf_counter() - t0, "loop_s": res.metadata["wall_s"]}


def scan() -> dict:
    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import ScanSetpoint, run_scan

    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.3, accel_m_s2=5.0, start_m=-0.15)
    t0 = time.perf_counter()
    res = run_scan("fmus/stage6dof.fmu", default_stage_controllers(), sp, seed=0, progress=False)
    m = res.metadata
    return {"total_s": time.perf_counter() - t0, "loop_s": m["wall_s"], "real_time": m["simulated_s"] / m["wall_s"],
            "engine": (m.get("engine") or {}).get("engine")}


PROBES = {"main": main_job, "report": report, "identification": identification, "scan": scan}

if __name__ == "__main__":
    print(json.dumps(PROBES[sys.argv[1]](*sys.argv[2:])))
