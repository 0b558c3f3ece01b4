"""Every performance goal of the paper study in one run: a baseline git ref against this tree.

Run from the repository root::

    python benchmarks/bench_all.py                    # against the newest tag (else a named commit)
    python benchmarks/bench_all.py --baseline main~5  # against any commit
    python benchmarks/bench_all.py --skip-main        # without the two whole-process main jobs

The baseline is checked out by ``git worktree`` into a temporary folder (:mod:`_baseline`) and
every measurement runs once against it and once against this tree, one after the other, as child
processes (:mod:`_probe`); the ratio is baseline / this tree (above 1: this tree is faster), the
load average before each run is printed beside it. Rows:

1. main job: ``casapeak design studies/paper.toml --out TMP`` as a subprocess, the FMU isolated as
   by default, report included, and its stages' times. Goal <= 6 s quiet.
2. 6x6 identification (the paper study's settings: 1-500 Hz, 1 Hz bins, 1 + 4 periods, seed 1).
   Goal <= 1.5 s.
3. the closed-loop scan loop (0.2 m/s over 0.3 m, 10 kHz, 1.68 s simulated), simulated seconds
   per wall second of the loop. Goal >= 30x real time.
4. report of this tree's main-job folder: every figure drawn, and re-made from unchanged stage
   files. Goals <= 2.5 s and <= 0.1 s quiet.
5. FRD of the 6x6 stage on 1000 points against python-control (``bench_frd.py``, this tree
   only: it compares with another library, not with a baseline). Goal >= 20x, <= 1e-9.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _baseline import ROOT, add_baseline_option, checked_out, default_ref, load, probe, table  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_baseline_option(parser)
    parser.add_argument("--skip-main", action="store_true", help="skip the two whole-process main jobs")
    parser.add_argument("--repeat", type=int, default=3, help="report drawings per tree (best of)")
    args = parser.parse_args(argv)
    ref = args.baseline or default_ref()
    rows = []

    def pair(what, key, fmt, *probe_args, goal=None, base_args=None, invert=False):
        base = probe(tree, what, *(base_args or probe_args))
        ours = probe(ROOT, what, *probe_args)
        b, o = base[key], ours[key]
        ratio = (o / b) if invert else (b / o)
        met = "" if goal is None else (" met" if goal(o) else " NOT met")
        rows.append((f"{what} {key}", fmt.format(b), fmt.format(o), ratio, f"{base['load']} | {ours['load']}{met}"))
        return base, ours

    print(f"casapeak bench_all against {ref}, {time.strftime('%Y-%m-%d %H:%M:%S')}, {load()}", flush=True)
    with checked_out(ref) as tree, tempfile.TemporaryDirectory() as tmp:
        if not args.skip_main:
            base, ours = pair("main", "wall_s", "{:.2f} s", str(Path(tmp) / "ours"), goal=lambda t: t <= 6.0,
                              base_args=[str(Path(tmp) / "base")])
            for stage in ("plant", "scan", "identification", "verification", "design", "report"):
                b, o = base["stages"].get(stage), ours["stages"].get(stage)
                if b is not None and o is not None:
                    rows.append((f"  stage {stage}", f"{b:.2f} s", f"{o:.2f} s", b / o, "from the main jobs' logs"))
        pair("identification", "wall_s", "{:.2f} s", goal=lambda t: t <= 1.5)
        pair("scan", "real_time", "{:.1f}x", goal=lambda r: r >= 30.0, invert=True)
        if not args.skip_main:
            folder = str(Path(tmp) / "ours")
            pair("report", "drawn_s", "{:.2f} s", folder, str(args.repeat), goal=lambda t: t <= 2.5)
            pair("report", "cached_s", "{:.3f} s", folder, "1", goal=lambda t: t <= 0.1)
    print(table(rows, ref))
    import bench_frd

    frd = bench_frd.main(["--repeat", "10"])
    print(f"FRD against python-control: {frd['speedup']:.1f}x, max rel diff {frd['max_rel_difference']:.1e} "
          f"(goal >= 20x, <= 1e-9), {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
