"""Wall time of ``casapeak report`` on one results folder, every figure drawn, before and after the
fast drawing path, against a report re-made from unchanged stage files (the figures are kept, only
the HTML is written), in one run.

Before: :func:`casapeak.report.figure_layout.classic_drawing` (constrained layout, a matplotlib
``Tick`` per tick, mathtext decade labels, RGBA PNGs at zlib level 6, one figure after the other).
After: the defaults (the measured layout, ticks drawn as a few artists, RGB PNGs, the figures drawn
on the machine's cores), and the same with one worker. ``--per-figure`` adds each figure's CPU
time to build and to save, before and after (one process, one figure after the other).

Run from the repository root: ``python benchmarks/bench_report.py RESULTS_FOLDER [--repeat 3]``
(e.g. the folder of ``casapeak design studies/paper.toml --out results/paper``). The folder is
copied to a temporary one first, so it is left as it was. Prints the times and their ratios.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _timing import best_of  # noqa: E402

from casapeak.report import figure_pool, plots  # noqa: E402
from casapeak.report.figure_layout import classic_drawing  # noqa: E402
from casapeak.report.run_files import read_run  # noqa: E402
from casapeak.report.study_figures import axis_loops, figure_specs  # noqa: E402
from casapeak.report.study_report import study_report  # noqa: E402


def per_figure(run_folder: Path, out: Path) -> list[tuple[str, float, float, float, float]]:
    """``(name, build_before, save_before, build_after, save_after)`` CPU seconds of each figure."""
    run = read_run(run_folder)
    specs = figure_specs(run, axis_loops(run))
    rows = {s.name: [] for s in specs}
    for classic in (True, False):
        with classic_drawing() if classic else contextlib.nullcontext():
            for spec in specs:
                t0 = time.process_time()
                drawn = spec.draw()
                t1 = time.process_time()
                plots.save_png(drawn, out / f"{spec.name}.png")
                rows[spec.name] += [t1 - t0, time.process_time() - t1]
    return [(name, *times) for name, times in rows.items()]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a complete results folder")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--per-figure", action="store_true", help="also each figure's build and save CPU time")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(args.folder, run)

        def drawn(workers: int | None = None, classic: bool = False):
            def once():
                shutil.rmtree(run / "figures", ignore_errors=True)
                if workers is not None:
                    os.environ[figure_pool.WORKERS_ENV] = str(workers)
                try:
                    with classic_drawing() if classic else contextlib.nullcontext():
                        study_report(run)
                finally:
                    os.environ.pop(figure_pool.WORKERS_ENV, None)
            return once

        t_classic = best_of(drawn(classic=True), args.repeat)
        t_fast = best_of(drawn(), args.repeat)
        t_fast_1 = best_of(drawn(workers=1), args.repeat)
        study_report(run)  # the figures exist and match the stage files
        t_cached = best_of(lambda: study_report(run), args.repeat)
        workers = figure_pool.default_workers() if figure_pool.fork_is_safe() else 1
        one, five, _ = os.getloadavg()
        print(f"load average {one:.1f} / {five:.1f} (1 / 5 min), {os.cpu_count()} cores")
        print(f"report, every figure drawn, before (classic drawing, serial): {t_classic:8.3f} s")
        print(f"report, every figure drawn, after ({workers} workers):            {t_fast:8.3f} s")
        print(f"report, every figure drawn, after (1 worker):               {t_fast_1:8.3f} s")
        print(f"report from unchanged stages (cached):                      {t_cached:8.3f} s")
        print(f"ratio before / after:                                       {t_classic / t_fast:8.1f}")
        print(f"ratio drawn / cached (after):                               {t_fast / t_cached:8.1f}")
        if args.per_figure:
            out = Path(tmp) / "figures"
            out.mkdir()
            rows = per_figure(run, out)
            print(f"\n{'figure':18s} {'before: build':>14s} {'save':>7s} {'after: build':>13s} {'save':>7s}  (CPU s)")
            for name, b0, s0, b1, s1 in rows:
                print(f"{name:18s} {b0:14.3f} {s0:7.3f} {b1:13.3f} {s1:7.3f}")
            tot = [sum(r[k] for r in rows) for k in range(1, 5)]
            print(f"{'total':18s} {tot[0]:14.3f} {tot[1]:7.3f} {tot[2]:13.3f} {tot[3]:7.3f}"
                  f"   sum {tot[0] + tot[1]:.3f} -> {tot[2] + tot[3]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
