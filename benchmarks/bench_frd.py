"""The stage's 6x6 FRD on the paper's 1000-point grid: casapeak against python-control, one run.

Baseline: ``control.StateSpace(...)(1j * omega)`` / ``control.frequency_response`` of the same
system. Reported as a speed ratio (goal >= 20x) and the largest relative difference
(goal <= 1e-9). Run: ``python benchmarks/bench_frd.py [--repeat N]``.
"""

from __future__ import annotations

import os

# Small matrices: BLAS threads only add overhead (and on a shared 2-core machine, contention).
# Both sides of the comparison run with the same setting; override with OPENBLAS_NUM_THREADS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402

import control  # noqa: E402
import numpy as np  # noqa: E402

from casapeak.frd import FRD, paper_grid_rad_s  # noqa: E402
from fmus.stage_model import linear_model  # noqa: E402

from _timing import best_of  # noqa: E402  (benchmarks/ is sys.path[0] when run as a script)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args(argv)
    lin = linear_model()
    A, B, C, D = lin["A"], lin["B"][:, :6], lin["C"], lin["D"][:, :6]
    omega = paper_grid_rad_s()
    sys = control.ss(A, B, C, D)
    ours = FRD.from_state_space(A, B, C, D, omega).response
    ref = control.frequency_response(sys, omega).complex.reshape(ours.shape)
    rel = float(np.max(np.abs(ours - ref) / np.abs(ref)))
    t_ours = best_of(lambda: FRD.from_state_space(A, B, C, D, omega), args.repeat)
    t_ref = best_of(lambda: control.frequency_response(sys, omega), max(3, args.repeat // 4))
    result = {"casapeak_ms": t_ours * 1e3, "python_control_ms": t_ref * 1e3, "speedup": t_ref / t_ours,
              "max_rel_difference": rel}
    print(f"6x6 stage FRD, {omega.size} points, {A.shape[0]} states (best of {args.repeat}):")
    print(f"  casapeak FRD.from_state_space   {t_ours * 1e3:8.3f} ms")
    print(f"  python-control frequency_response {t_ref * 1e3:8.3f} ms")
    print(f"  speed-up {t_ref / t_ours:6.1f}x (goal >= 20x), max relative difference {rel:.2e} (goal <= 1e-9)")
    return result


if __name__ == "__main__":
    main()
