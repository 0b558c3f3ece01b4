"""Time to linearise the shipped FMUs: directional derivatives vs finite differences, and the
cost of worker-process isolation, all measured in the same run.

Run from the repository root::

    python benchmarks/bench_linearise.py            # best of 30 repeats
    python benchmarks/bench_linearise.py --repeat 5

Also the time per simulated second of an fmpy simulation run through ``FMUModel.run`` (where
the FMU lives: in-process or in the worker), to show the isolation cost of simulation work.

Each linearisation is a complete request (fresh instance, parameters, initialisation, states,
Jacobians); 'isolated' adds the round trip to the worker process. The worker start-up (a new
interpreter importing numpy and fmpy, extracting and loading the FMU) is paid once per loaded FMU
and is reported separately as the load time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from casapeak.fmu import load_fmu  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_of  # noqa: E402

# label -> (path, linearisation states, simulation kind, force input)
FMUS = {
    "stage6dof (FMI 3, 16 states, 12 in, 6 out)": (REPO / "fmus" / "stage6dof.fmu", {"pos_x": 0.004},
                                                   "ModelExchange", "F_x"),
    "twomass_fmi2 (FMI 2, 4 states, 2 in, 3 out)": (REPO / "fmus" / "twomass_fmi2.fmu", None,
                                                     "CoSimulation", "F"),
}


SIM_STOP_S = 0.2


def simulate(context, stop_time_s: float, fmi_type: str, force_input: str):
    """fmpy simulation of the extracted FMU with a 50 Hz, 10 N sine on ``force_input``."""
    import fmpy
    import numpy as np

    t = np.arange(0.0, stop_time_s + 1e-4, 1e-4)
    inputs = [v.name for v in context.description.variables if v.causality == "input"]
    signal = np.zeros(t.size, dtype=[("time", float)] + [(n, float) for n in inputs])  # others 0
    signal["time"], signal[force_input] = t, 10.0 * np.sin(2 * np.pi * 50.0 * t)
    result = fmpy.simulate_fmu(str(context.unzip_dir), fmi_type=fmi_type, stop_time=stop_time_s,
                               output_interval=1e-4, input=signal, solver="CVode")
    return len(result)


def run(repeat: int = 30) -> dict:
    """Measure; returns {fmu label: {'load_s': {...}, 'linearise_s': {(method, isolated): s}}}."""
    results = {}
    # run() pickles functions by module name: use this file's function under its module name, not
    # as __main__.simulate, which a worker process could not import
    from bench_linearise import simulate as sim

    for label, (path, states, sim_kind, force) in FMUS.items():
        if not path.is_file():
            print(f"skipping {label}: {path} not built (python -m fmus.build)")
            continue
        entry = {"load_s": {}, "linearise_s": {}, "sim_s_per_s": {}}
        for isolated in (False, True):
            t0 = time.perf_counter()
            model = load_fmu(path, isolated=isolated)
            entry["load_s"][isolated] = time.perf_counter() - t0
            methods = ["finite-difference"]
            if model.provides_directional_derivatives:
                methods = ["directional", "finite-difference", "auto"]
            with model:
                for method in methods:
                    entry["linearise_s"][(method, isolated)] = best_of(
                        lambda: model.linearise(states=states, method=method), repeat)
                entry["sim_s_per_s"][isolated] = best_of(
                    lambda: model.run(sim, SIM_STOP_S, sim_kind, force), max(3, repeat // 10)) / SIM_STOP_S
        results[label] = entry
    return results


def report(results: dict) -> str:
    lines = []
    for label, entry in results.items():
        lines.append(label)
        lines.append(f"  load: in-process {entry['load_s'][False] * 1e3:8.1f} ms   isolated (worker start) "
                     f"{entry['load_s'][True] * 1e3:8.1f} ms   ratio {entry['load_s'][True] / entry['load_s'][False]:5.1f}x")
        methods = sorted({m for m, _ in entry["linearise_s"]}, key=["directional", "finite-difference", "auto"].index)
        for method in methods:
            local = entry["linearise_s"][(method, False)]
            iso = entry["linearise_s"][(method, True)]
            lines.append(f"  linearise {method:17s}: in-process {local * 1e3:7.2f} ms   isolated {iso * 1e3:7.2f} ms   "
                         f"isolated/in-process {iso / local:5.2f}x")
        sim = entry["sim_s_per_s"]
        lines.append(f"  simulation (fmpy CVode, 0.1 ms output): in-process {sim[False]:6.3f} s per simulated s   "
                     f"isolated {sim[True]:6.3f} s per simulated s   isolated/in-process {sim[True] / sim[False]:5.2f}x")
        if ("directional", False) in entry["linearise_s"]:
            for isolated in (False, True):
                fd = entry["linearise_s"][("finite-difference", isolated)]
                dd = entry["linearise_s"][("directional", isolated)]
                where = "isolated" if isolated else "in-process"
                lines.append(f"  FD/DD time ratio ({where}): {fd / dd:5.2f}x")
    return "\n".join(lines)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=30)
    args = parser.parse_args()
    print(report(run(args.repeat)))
