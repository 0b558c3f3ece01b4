"""Wall time of ``casapeak report`` on one results folder: every figure drawn, against a report
re-made from unchanged stage files (the figures are kept, only the HTML is written), in one run.

Run from the repository root: ``python benchmarks/bench_report.py RESULTS_FOLDER [--repeat 3]``
(e.g. the folder of ``casapeak design studies/paper.toml --out results/paper``). The folder is
copied to a temporary one first, so it is left as it was. Prints both times and their ratio.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _timing import best_of  # noqa: E402

from casapeak.report.study_report import study_report  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a complete results folder")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(args.folder, run)

        def full():
            shutil.rmtree(run / "figures", ignore_errors=True)
            study_report(run)

        def resumed():
            study_report(run)

        t_full = best_of(full, args.repeat)
        study_report(run)  # the figures exist and match the stage files
        t_resumed = best_of(resumed, args.repeat)
    print(f"report with every figure drawn:         {t_full:8.3f} s")
    print(f"report from unchanged stages (cached):  {t_resumed:8.3f} s")
    print(f"ratio drawn / cached:                   {t_full / t_resumed:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
