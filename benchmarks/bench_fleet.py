"""Benchmark: the same fleet on a local Dask cluster of 1 and of 2 workers, in one run.

Run from the repo root::

    python benchmarks/bench_fleet.py              # the fleet 'casapeak init --fleet' writes (8 variants)
    python benchmarks/bench_fleet.py --quick      # 4 of its variants, grid of 200 points, 0.6 s scans

Each run goes into a fresh folder (no resume), so every run does the same work: every variant's
study (plant, controllers, scan, spectrum, design by both solvers, evaluation), the robust design,
and the held-out scans with the robust filter. The worker counts alternate 1, 2, 2, 1 and the best
run of each is kept. Prints the wall times, the 1-versus-2 worker
ratio (ideal 2; the nanny's MALLOC_TRIM_THRESHOLD_ is unset in the workers, see
casapeak/fleet/cluster.py) and the mean time per variant study as measured inside the workers.
The machine's load is printed beside the numbers: on a shared machine the ratio is bounded by
the CPU time the other users leave. Linux's autogroup scheduling (``/proc/sys/kernel/
sched_autogroup_enabled`` = 1) shares the CPU fairly between sessions, not processes, so the
workers of one session share that session's slice: while other sessions keep the cores busy, a
second worker cannot add CPU time. Each run therefore also times four equal pure-Python CPU
tasks on the same cluster (no I/O, no shared state): their 1-versus-2 ratio is the ceiling the
machine allowed at that moment, measured in the same run.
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


def _spin(n: int) -> int:
    """Pure-Python CPU work (no I/O, no shared state): the machine's own parallelism, as a baseline."""
    total = 0
    for k in range(n):
        total += k * k % 7
    return total


def _spin_baseline(client, tasks: int = 4, n: int = 3_000_000) -> float:
    """Wall time of ``tasks`` equal CPU-bound tasks on the cluster: what 1 vs 2 workers can gain now."""
    client.submit(_spin, 10, pure=False).result()       # workers warm
    t0 = time.perf_counter()
    client.gather([client.submit(_spin, n, pure=False) for _ in range(tasks)])
    return time.perf_counter() - t0


def run(quick: bool = False, order=(1, 2, 2, 1)) -> dict:
    """Wall time of the fleet on each worker count, fresh folders each time; the best run per count.

    The counts alternate (1, 2, 2, 1: a drift of the machine's load hits both alike) and the
    fastest run of each is kept, as ``benchmarks/_timing.py`` does: on a shared machine the
    minimum is the stable statistic.
    """
    from casapeak.fleet import fleet_client, run_fleet

    fleet = _fleet(quick)
    results: dict[int, dict] = {}
    root = Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    try:
        for i, n in enumerate(order):
            load = os.getloadavg()[0]
            with fleet_client(workers=n) as client:
                spin = _spin_baseline(client)
                t0 = time.perf_counter()
                res = run_fleet(fleet, root / f"run{i}_w{n}", client=client, progress=False, report=False)
                wall = time.perf_counter() - t0
            row = {"wall_s": wall, "variant_mean_s": res.summary["timings_s"]["variant_mean_s"],
                   "studies_s": res.summary["timings_s"]["studies_s"], "load_before": load,
                   "failed": res.summary["failed"], "robust_alpha": res.robust.get("alpha"), "runs": [wall],
                   "spin_s": spin}
            print(f"  run {i + 1}/{len(order)}: {n} worker(s) {wall:6.1f} s, CPU baseline {spin:5.2f} s "
                  f"(load average before {load:.1f})")
            if n in results:
                row["runs"] = results[n]["runs"] + [wall]
                row["spins"] = results[n]["spins"] + [spin]
                if wall >= results[n]["wall_s"]:
                    results[n]["runs"], results[n]["spins"] = row["runs"], row["spins"]
                    continue
            else:
                row["spins"] = [spin]
            results[n] = row
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return results


def _spins(res: dict, n: int) -> list[float]:
    return res[n]["spins"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="4 variants at reduced size")
    args = parser.parse_args()
    fleet = _fleet(args.quick)
    try:
        autogroup = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        autogroup = "unknown"
    print(f"fleet: {len(fleet.variants)} variants ({len(fleet.training)} training, {len(fleet.held_out)} held out); "
          f"{os.cpu_count()} CPUs; autogroup scheduling: {autogroup}")
    res = run(args.quick)
    for n, r in sorted(res.items()):
        print(f"{n} worker(s): best {r['wall_s']:7.1f} s total (runs {', '.join(f'{w:.1f}' for w in r['runs'])}), "
              f"studies {r['studies_s']:6.1f} s, "
              f"{r['variant_mean_s']:5.2f} s per variant study (inside the worker); "
              f"load average before: {r['load_before']:.1f}; failed: {r['failed'] or 'none'}")
    ratio = res[1]["wall_s"] / res[2]["wall_s"]
    studies = res[1]["studies_s"] / res[2]["studies_s"]
    spin = min(r for r in _spins(res, 1)) / min(r for r in _spins(res, 2))
    print(f"speed-up 1 -> 2 workers: {ratio:.2f}x whole fleet, {studies:.2f}x variant studies "
          f"(goal >= 1.7x; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"the machine's own 1 -> 2 worker speed-up on pure CPU tasks in the same runs: {spin:.2f}x "
          "(the ceiling other sessions leave)")
    print(f"robust alpha (same on both): {res[1]['robust_alpha']} / {res[2]['robust_alpha']}")


if __name__ == "__main__":
    main()
