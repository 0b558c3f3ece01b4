"""Study: where each condition binds - the circle (20), Gershgorin (21) and sensitivity (22) conditions.

On the shipped stage with the paper's settings only the sensitivity condition (22) limits alpha,
and the optimum sits on the bound rho = 1. The paper's point is that the MIMO conditions limit how
hard (how wide) a peak filter may push. This study makes each condition bind by physical changes
of the stage or its loop, never by tuning the stage to the paper's numbers:

- tighter margins (6 dB / 30 deg, 7 dB / 35 deg) and a more aggressive x controller (higher
  crossover): the circle condition (20) caps rho;
- stronger coupling of x into the other axes (a CoG offset and actuator placement errors, a
  measured point far from the CoG), with the paper's wide Gershgorin band: condition (21);
- the cogging's harmonic content: a sweep of the 2nd harmonic's amplitude (3rd off), to find where
  the optimal rho leaves the interior (a narrow filter, as the paper's rho = 0.0065) for the
  bound rho = 1. It is run with two estimates of the disturbance spectrum: the project's default
  (Hann window, ``|d|`` interpolated between the FFT bins onto the design grid) and a
  non-leaking one (rectangular window over a whole number of cogging periods, ``|d|`` only at
  the grid point nearest each FFT bin, "bins only").

What the sweep shows on this stage (full size, ``python -m studies.binding``): the optimum stays
on the bound rho = 1 for every amplitude from 0 to 1.5 N under both estimates, and the
sensitivity condition (22) alone binds; only the binding row moves. With the Hann estimate it is
the window's main lobe next to the line (5.93 Hz) up to 0.15 N and the 2nd harmonic (13.3 Hz)
from 0.5 N; with the bins-only estimate the low-frequency floor bin at 1.48 Hz up to 0.05 N and
13.3 Hz from 0.15 N. Every one of these rows lies off the filter frequency, where a wider filter
adds loop gain, so a narrow filter never wins through (22) here: the narrow, interior optima of
this study come from the circle (20) or Gershgorin (21) condition capping the width (7 dB / 35
deg: rho = 0.0169; strong coupling: rho = 0.21). The paper's interior rho = 0.0065 needs a
disturbance whose binding rows sit at the line itself (which an undamped filter, eta = 0,
rejects completely) and nowhere else; with this stage's floor vibration, sensor noise and
cogging harmonics there is always such a row off the line.

For every case: the exact maximum of ``alpha_star`` over the filter parameters
(:func:`casapeak.design.global_check.exact_maximum`), the binding constraint and its frequency
(:func:`casapeak.design.crosscheck.regime`), the exact 99 % range of rho, the alpha-rho profile
and the Nyquist diagram of ``L_x`` with the margin circle and the Gershgorin bands.

Outputs in ``out_dir``: ``binding.{md,json}`` and per case ``profile_<case>.png`` /
``nyquist_<case>.png``.

Run: ``python -m studies.binding --out results/binding`` (``--reduced``: short scans, coarse grid).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.strict_json import dumps

from studies.cases import unique_cases
from studies.tables import cell

__all__ = ["Case", "binding_cases", "harmonic_sweep_cases", "markdown_table", "run"]

STAGE_FMU = Path(__file__).resolve().parents[1] / "fmus" / "stage6dof.fmu"
INPUTS = ["F_x", "F_y", "T_z", "F_z", "T_x", "T_y"]
OUTPUTS = ["x", "y", "theta_z", "z", "theta_x", "theta_y"]


# The numpydoc layout of a record class; its fields are this study's own.
@dataclass(frozen=True)
class Case:
    """One physical variant of the stage or its loop.

    Attributes
    ----------
    name : str
    change : str
        The physical change in plain words.
    parameters : mapping
        FMU parameters (the stage model's names).
    tuning : mapping
        Controller tuning knobs (``casapeak.controllers.DEFAULT_TUNING``, e.g. ``crossover_x_hz``).
    gm_db, pm_deg : float
        Margins of the circle condition (20).
    band : (float, float)
        Gershgorin band as factors of the crossover (paper: 0.5, 2).
    window, mapping : str
        Error-spectrum window (``"hann"``, ``"boxcar"``) and how ``|d|`` reaches the grid
        (``"interpolate"``, or ``"bins"``: only at the grid point nearest each FFT bin).
    group : str
        ``"binding"`` (the table of binding conditions) or ``"sweep"`` (the harmonic sweep).
    """

    name: str
    change: str
    parameters: Mapping[str, float] = field(default_factory=dict)
    tuning: Mapping[str, float] = field(default_factory=dict)
    gm_db: float = 4.0
    pm_deg: float = 20.0
    band: tuple[float, float] = (0.5, 2.0)
    window: str = "hann"
    mapping: str = "interpolate"
    group: str = "binding"


#: Coupling of x into theta_z / theta_y: the CoG 20 mm off in y and 10 mm in z (a payload placed
#: off centre) and the measured point 80 mm off the CoG in y and z (defaults 0.2 / 0.1 mm, 20 / 25 mm).
STRONG_COUPLING = {"cog_offset_y_m": -20e-3, "cog_offset_z_m": 10e-3, "meas_point_y_m": -0.08,
                   "meas_point_z_m": 0.08}


def binding_cases() -> list[Case]:
    """The cases of the binding table."""
    return [
        Case("paper settings", "none: the shipped stage, 4 dB / 20 deg"),
        Case("margins 6 dB / 30 deg", "tighter margins of the circle condition", gm_db=6.0, pm_deg=30.0),
        Case("margins 7 dB / 35 deg", "tighter margins of the circle condition", gm_db=7.0, pm_deg=35.0),
        Case("aggressive x controller", "x crossover 55 -> 75 Hz and no extra phase lead at crossover (less "
             "phase margin left for the filter's lag)", tuning={"crossover_x_hz": 75.0, "phase_lead_deg": 0.0}),
        Case("strong coupling", "CoG offset 20 mm (y) and 10 mm (z), measured point 80 mm off the CoG in y and z",
             parameters=STRONG_COUPLING),
        Case("no cogging harmonics, bins only", "cogging without 2nd/3rd harmonic; rectangular window, |d| at "
             "the bins only", parameters={"cogging_amp2_N": 0.0, "cogging_amp3_N": 0.0}, window="boxcar",
             mapping="bins"),
    ]


def harmonic_sweep_cases(amplitudes_n: Sequence[float] = (0.0, 0.05, 0.15, 0.5, 1.5)) -> list[Case]:
    """The 2nd-harmonic sweep (3rd harmonic off), under both spectrum estimates."""
    out = []
    for est, window, mapping in (("hann+interpolate", "hann", "interpolate"), ("boxcar+bins", "boxcar", "bins")):
        for a2 in amplitudes_n:
            out.append(Case(f"A2 = {a2:g} N ({est})", f"2nd cogging harmonic {a2:g} N (default 1.5 N), 3rd off",
                            parameters={"cogging_amp2_N": float(a2), "cogging_amp3_N": 0.0}, window=window,
                            mapping=mapping, group="sweep"))
    return out


class _Stage:
    """Plant, controllers and one scan of the stage for a set of parameters and tuning knobs."""

    def __init__(self, parameters: Mapping[str, float], tuning: Mapping[str, float], scan_s: float, grid_n: int):
        from casapeak.controllers import default_stage_controllers
        from casapeak.fmu import load_fmu
        from casapeak.frd import FRD, paper_grid_rad_s
        from casapeak.loop import LOOP_DELAY_S
        from casapeak.scan import ScanSetpoint, run_scan

        model = load_fmu(STAGE_FMU, isolated=False)
        try:
            lin = model.linearise(inputs=INPUTS, outputs=OUTPUTS, parameters=dict(parameters))
            values = {v.name: float(v.start) for v in model.variables(causality="parameter")
                      if isinstance(v.start, (int, float)) and not isinstance(v.start, bool)}
        finally:
            close = getattr(model, "close", None)
            if close is not None:
                close()
        values.update(parameters)
        self.controllers = default_stage_controllers({**values, **tuning})
        self.omega = paper_grid_rad_s(grid_n, 1.0, 500.0)
        self.P = FRD.from_state_space(lin.A, lin.B, lin.C, lin.D, self.omega, inputs=lin.inputs, outputs=lin.outputs,
                                      input_delay_s=LOOP_DELAY_S)
        self.C = self.controllers.frd(self.omega)
        v = 0.2
        length = v * scan_s
        sp = ScanSetpoint(velocity_m_s=v, scan_length_m=length, start_m=-length / 2, axis="x")
        self.scan = run_scan(STAGE_FMU, self.controllers, sp, seed=0, parameters=dict(parameters), progress=False)
        self.cogging_hz = v / values.get("cogging_pitch_m", 0.03)


def _bins_only(d_spec, omega: np.ndarray) -> np.ndarray:
    """``|d|`` only at the grid point nearest each FFT bin (the largest if several), zero elsewhere."""
    f_grid = omega / (2 * np.pi)
    out = np.zeros((d_spec.bins_value.shape[0], omega.size))
    idx = np.abs(f_grid[None, :] - d_spec.bins_freq_hz[:, None]).argmin(axis=1)
    mag = np.abs(d_spec.bins_value)
    for k, i in enumerate(idx):
        out[:, i] = np.maximum(out[:, i], mag[:, k])
    return out


def _axis_problem(stage: _Stage, case: Case):
    from casapeak.design import DesignProblem, DesignSettings, PeakFilterSpec
    from casapeak.spectrum import disturbance_spectrum, error_spectrum, peak_frequency_hz

    res = stage.scan
    e_spec = error_spectrum(res.t_s, res.error, window=case.window, t_window_s=tuple(res.constant_velocity_window),
                            axes=OUTPUTS)
    S = (stage.P @ stage.C).sensitivity()
    d = disturbance_spectrum(e_spec, S, mapping="interpolate")
    d_abs = d.abs if case.mapping == "interpolate" else _bins_only(d, stage.omega)
    f0 = float(peak_frequency_hz(e_spec, "x", band=(1.0, 100.0)))
    settings = DesignSettings(gm_db=case.gm_db, pm_deg=case.pm_deg, band_factors=tuple(case.band))
    prob = DesignProblem(stage.P, stage.C, d_abs, {"x": PeakFilterSpec(f0)}, settings)
    return prob, prob.axis("x"), f0


def analyse(stage: _Stage, case: Case, out_dir: Path | None = None, figures: bool = True) -> dict:
    """One case: exact optimum, regime, 99 % range, profile and Nyquist (figures when ``out_dir``)."""
    from casapeak.design.crosscheck import regime
    from casapeak.design.global_check import exact_maximum
    from casapeak.design.near_optimal import near_optimal_range

    prob, ap, f0 = _axis_problem(stage, case)
    opt = exact_maximum(ap)
    # "<name>_margin" of every stability condition of the problem's registry (None: no rows)
    stab = [c.name for c in ap.conditions if c.stability]
    if not opt.alpha > 0:
        worst = {k.kind: k.worst_margin for k in ap.check(ap.q_start(), 1.0).kinds}
        return {"case": case.name, "group": case.group, "change": case.change, "f0_hz": f0, "alpha": 0.0, "rho": None,
                "binding": "infeasible", "binding_frequency_hz": None, "rho_interior": None, "rho_range_99": None,
                **{f"{k}_margin": worst.get(k) for k in stab},
                "text": "the loop without peak filter already violates (20) or (21): no filter is feasible",
                "parameters": dict(case.parameters), "tuning": dict(case.tuning), "figures": {}}
    reg = regime(ap, opt.q, opt.alpha)
    rng = near_optimal_range(ap, opt.q, opt.alpha, 0.99)
    spec = ap.filters[0]
    rho = np.logspace(np.log10(spec.rho_min), np.log10(spec.rho_max), 300)
    Q = np.repeat(opt.q[None, :], rho.size, axis=0)
    Q[:, 0] = rho
    alpha = ap.batch_alpha_star(Q)
    row = {"case": case.name, "group": case.group, "change": case.change, "f0_hz": f0, "alpha": opt.alpha,
           "rho": opt.params[0]["rho"], "binding": reg["binding"], "binding_frequency_hz": reg["frequency_hz"],
           "rho_interior": reg["rho_interior"], "rho_range_99": [rng.rho_lo, rng.rho_hi],
           **{f"{k}_margin": reg["margins"].get(k, {}).get("worst_margin") for k in stab},
           "text": reg["text"], "parameters": dict(case.parameters), "tuning": dict(case.tuning),
           "gm_db": case.gm_db, "pm_deg": case.pm_deg, "band": list(case.band), "window": case.window,
           "mapping": case.mapping, "profile": {"rho": rho, "alpha": alpha}, "figures": {}}
    if figures and out_dir is not None:
        from casapeak.report.plots import alpha_profile, nyquist_margins

        slug = "".join(c if c.isalnum() else "_" for c in case.name).strip("_")
        ok = alpha > 0
        if ok.any():
            row["figures"]["profile"] = str(alpha_profile(
                out_dir / f"profile_{slug}.png", rho[ok], alpha[ok], near_optimal_band=(rng.rho_lo, rng.rho_hi),
                markers={"exact optimum": (opt.params[0]["rho"], opt.alpha)},
                title=f"{case.name}: {reg['binding']} binds at {reg['frequency_hz']:.3g} Hz"))
        var = ap.variants[0]
        L0 = var.loop
        q_plot = opt.q.copy()
        q_plot[1] = max(q_plot[1], 1e-3)          # a damped denominator for drawing (eta = 0 is a pole at f0)
        L1 = ap.loop_with_filters(q_plot)
        r_g0 = var.lam * np.abs(L0)
        r_g1 = var.lam * np.abs(L1)
        row["figures"]["nyquist"] = str(nyquist_margins(
            out_dir / f"nyquist_{slug}.png", L0, L1, ap.sigma, ap.r_m, gershgorin_radius_before=r_g0,
            gershgorin_radius_after=r_g1, band_mask=var.lam > 0, freq_hz=ap.freq_hz, title=case.name))
    return row




def markdown_table(rows: Sequence[dict]) -> str:
    from casapeak.design.conditions import stability_conditions

    margins = tuple(f"{c.name}_margin" for c in stability_conditions())
    cols = ("case", "binding", "binding_frequency_hz", "alpha", "rho", "rho_interior", "rho_range_99",
            *margins, "change")
    heads = {"binding_frequency_hz": "at [Hz]", "rho_range_99": "rho within 1 %", "rho_interior": "interior",
             **{m: m.replace("_", " ") for m in margins}, "gershgorin_margin": "Gershgorin margin"}
    lines = []
    for group, title in (("binding", "Where each condition binds"), ("sweep", "Sweep of the 2nd cogging harmonic")):
        sel = [r for r in rows if r["group"] == group]
        if not sel:
            continue
        lines += [f"## {title}", "", "| " + " | ".join(heads.get(c, c) for c in cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(cell(r[c]) for c in cols) + " |" for r in sel]
        lines.append("")
    lines.append("alpha and rho: the exact maximum of alpha*(rho, eta) (closed form, fine 1-D search and refinement); "
                 "binding: the condition whose worst margin is 0 at the optimum ((22): the circle and Gershgorin "
                 "conditions are slack there).")
    return "\n".join(lines) + "\n"


def run(out_dir, reduced: bool = False, cases: Sequence[Case] | None = None, figures: bool = True,
        log: Callable[[str], None] = print) -> dict:
    """Analyse every case (default: :func:`binding_cases` and :func:`harmonic_sweep_cases`).

    Returns
    -------
    dict
        ``rows`` (one per case), ``files`` (table paths), ``wall_time_s``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = unique_cases(binding_cases() + harmonic_sweep_cases() if cases is None else cases, "case")
    scan_s, grid_n = (0.45, 300) if reduced else (1.5, 1000)
    t0 = time.perf_counter()
    stages: dict = {}
    rows = []
    for c in cases:
        key = (tuple(sorted(c.parameters.items())), tuple(sorted(c.tuning.items())))
        if key not in stages:
            stages[key] = _Stage(c.parameters, c.tuning, scan_s, grid_n)
        row = analyse(stages[key], c, out, figures)
        rows.append(row)
        log(f"[{c.name}] {row['binding']} binds at {cell(row['binding_frequency_hz'])} Hz; alpha "
            f"{row['alpha']:.6g}, rho {cell(row['rho'])} ({'interior' if row['rho_interior'] else 'bound'})")
    files = {"markdown": Path(atomic_write_text(out / "binding.md", markdown_table(rows))),
             "json": Path(atomic_write_text(out / "binding.json", dumps({"rows": rows}, indent=1)))}
    return {"rows": rows, "files": files, "wall_time_s": time.perf_counter() - t0}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.binding", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/binding", help="output folder (default: %(default)s)")
    ap.add_argument("--reduced", action="store_true", help="short scans and a coarse grid")
    args = ap.parse_args(argv)
    from casapeak.exceptions import CasapeakError

    try:
        res = run(args.out, reduced=args.reduced)
    except CasapeakError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(res["rows"]))
    print(f"tables: {', '.join(str(p) for p in res['files'].values())}; {res['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
