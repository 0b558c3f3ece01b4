"""Benchmark: the same fleet on a local Dask cluster of 1 and of 2 workers, in one run.

Run from the repo root::

    python benchmarks/bench_fleet.py              # the fleet 'casapeak init --fleet' writes (8 variants)
    python benchmarks/bench_fleet.py --quick      # 4 of its variants, grid of 200 points, 0.6 s scans

Each configuration runs into a fresh folder (no resume), so both do the same work: every variant's
study (plant, controllers, scan, spectrum, design by both solvers, evaluation), the robust design,
and the held-out scans with the robust filter. Prints the wall time of each, the 1-versus-2 worker
ratio (ideal 2; the nanny's MALLOC_TRIM_THRESHOLD_ is unset in the workers, see
casapeak/fleet/cluster.py) and the mean time per variant study as measured inside the workers.
The machine's load is printed beside the numbers: on a shared machine the ratio is bounded by
the cores that are free, not by the code.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import tomllib
from pathlib import Path


def _fleet(quick: bool):
    from casapeak.fleet import fleet_from_dict
    from casapeak.fleet.shipped import shipped_fleet_text

    raw = tomllib.loads(shipped_fleet_text())
    if quick:
        raw["distributions"][0]["count"] = 4
        raw["split"]["held_out_count"] = 1
        raw["study"]["grid"]["n"] = 200
        raw["study"]["scan"]["constant_velocity_s"] = 0.6
    return fleet_from_dict(raw, source="shipped fleet" + (" (quick)" if quick else ""))


def run(quick: bool = False, workers=(1, 2)) -> dict:
    """Wall time of the fleet on each worker count (fresh folders); returns the numbers."""
    from casapeak.fleet import run_fleet

    fleet = _fleet(quick)
    results = {}
    root = Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    try:
        for n in workers:
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            res = run_fleet(fleet, root / f"w{n}", workers=n, progress=False, report=False)
            wall = time.perf_counter() - t0
            results[n] = {"wall_s": wall, "variant_mean_s": res.summary["timings_s"]["variant_mean_s"],
                          "studies_s": res.summary["timings_s"]["studies_s"], "load_before": load,
                          "failed": res.summary["failed"], "robust_alpha": res.robust.get("alpha")}
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="4 variants at reduced size")
    args = parser.parse_args()
    fleet = _fleet(args.quick)
    print(f"fleet: {len(fleet.variants)} variants ({len(fleet.training)} training, {len(fleet.held_out)} held out); "
          f"{os.cpu_count()} CPUs")
    res = run(args.quick)
    for n, r in res.items():
        print(f"{n} worker(s): {r['wall_s']:7.1f} s total, studies {r['studies_s']:6.1f} s, "
              f"{r['variant_mean_s']:5.2f} s per variant study (inside the worker); "
              f"load average before: {r['load_before']:.1f}; failed: {r['failed'] or 'none'}")
    ratio = res[1]["wall_s"] / res[2]["wall_s"]
    studies = res[1]["studies_s"] / res[2]["studies_s"]
    print(f"speed-up 1 -> 2 workers: {ratio:.2f}x whole fleet, {studies:.2f}x variant studies "
          f"(goal >= 1.7x; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"robust alpha (same on both): {res[1]['robust_alpha']} / {res[2]['robust_alpha']}")


if __name__ == "__main__":
    main()
