"""Wall time of the study report on one results folder, every figure drawn and re-made from unchanged
stage files, a baseline git ref against this tree.

Run from the repository root: ``python benchmarks/bench_report.py RESULTS_FOLDER [--repeat 3]
[--baseline REF]`` (e.g. the folder of ``casapeak design studies/paper.toml --out results/paper``).
The folder is copied to a temporary one for each run, so it is left as it was. The baseline is
checked out by ``git worktree`` (:mod:`_baseline`); both run one after the other, as child
processes, with the load average before each printed beside the times.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _baseline import ROOT, add_baseline_option, checked_out, default_ref, probe, table  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a complete results folder")
    parser.add_argument("--repeat", type=int, default=3)
    add_baseline_option(parser)
    args = parser.parse_args(argv)
    ref = args.baseline or default_ref()
    folder = str(args.folder.resolve())
    with checked_out(ref) as tree:
        base = probe(tree, "report", folder, str(args.repeat))
        ours = probe(ROOT, "report", folder, str(args.repeat))
    rows = [(f"report, figures drawn ({key})", f"{base[key]:.3f} s", f"{ours[key]:.3f} s", base[key] / ours[key],
             f"{base['load']} | {ours['load']}") for key in ("first_drawn_s", "drawn_s", "cached_s")]
    print(table(rows, ref))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
