"""The whole loop from data: hand-tuned, "auto" and "designed" fixed controllers, each with its peak filter.

For every plant and every controller preset the study runs the ordinary pipeline (``casapeak
design``), unchanged: the controllers stage builds the preset's fixed controllers, and the design
stage then designs the peak filters ON those controllers, as for every preset, and the verification
scans the nonlinear FMU again with them. With ``controllers.designed_window_lines = "joint"`` the
controllers' own problem tunes peak filters as well (one IPOPT problem, the rows of the loop with
them included), and the verification scans those too, in place of the design stage's: both ways
of designing the filters compared on the plant. Side by side per plant and preset: the scanned axis's
loop with its filter (crossover, upper and lower gain margin, phase margin, the margin circle's
clearance, all from the design stage's dense-grid check, ``casapeak.dense_check``), the filter's
alpha, the scanned axis's peak-to-peak error measured on the FMU without and with the filter
(``verification.json``) and the verdict (``verdict.json``); on the shipped stage also every
axis's unfiltered margins from the controllers stage.

Plants:

- the shipped stage ``fmus/stage6dof.fmu`` with ``studies/paper.toml`` (hand preset
  ``stage-default``);
- a current loop ``L di/dt = V - R i`` (L = 2 mH, R = 1 ohm), built here as an FMI 3.0 Model
  Exchange FMU with CasADi's DaeBuilder; configuration from ``casapeak init --fmu`` (hand preset
  ``rigid-body``);
- two masses on springs ``fmus/twomass_fmi2.fmu`` (``F -> x_load``, type 0: a spring to the
  ground); configuration from ``casapeak init --fmu`` (hand preset ``rigid-body``).

Run: ``python -m studies.whole_loop --out results/whole_loop`` (writes ``whole_loop.json`` and
``whole_loop.md`` there, one results folder per plant and preset).

Measured on this machine (2026-12-24, the scanned axis's peak-to-peak in the evaluation's window on
the FMU, without / with the peak filter the design stage offered; "no filter": none offered; the
last column the peak filters of the joint problem, ``designed_window_lines = "joint"``):

=============  ========================  ========  ===========  ========================  ==================
plant          preset                    f_c [Hz]  without      with filter (FMU)         joint filter (FMU)
=============  ========================  ========  ===========  ========================  ==================
stage (x)      stage-default             56.7      13.4 um      3.61 um (-73.0 %)
stage (x)      auto                      54.6      12.0 um      3.07 um (-74.3 %)
stage (x)      designed                  127.1     0.886 um     0.359 um (-59.5 %)
stage (x)      designed window (*)       125.9     0.879 um     0.353 um (-59.8 %)
stage (x)      designed window, left(*)  125.1     0.883 um     0.353 um (-60.1 %)
stage (x)      designed window, filt.(*) 125.5     0.880 um     0.353 um (-59.9 %)
stage (x)      designed window, joint(*) 125.1     0.883 um     0.353 um (-60.1 %)      0.353 um (-60.1 %)
current loop   rigid-body                -         pre-condition fails: L never crosses 0 dB on [1, 500] Hz
current loop   auto                      53.1      167 nA       50.5 nA (-69.8 %)
current loop   designed                  179.5     40.9 nA      18.0 nA (-55.9 %)
springs        rigid-body                10.6      1.63 um      0.0167 um (-99.0 %)
springs        auto                      10.1      1.55 um      0.0077 um (-99.5 %)
springs        designed                  7.3       2.02 um      1.44 um (-28.5 %)
springs        designed 6 dB/25 deg      13.5      1.26 um      0.0412 um (-96.7 %)
springs        designed window           12.4      1.02 um      0.0515 um (-95.0 %)
springs        designed 6/25 window      15.1      0.477 um     0.0984 um (-79.3 %)
springs        designed window, left     7.9       1.71 um      0.330 um (-80.7 %)
springs        designed window, filt.    9.0       1.40 um      0.0286 um (-98.0 %)
springs        designed window, joint    9.0       1.38 um      0.0326 um (-97.6 %)     0.0344 um (-97.5 %)
springs        designed 6/25 w., joint   10.1      1.39 um      0.0234 um (-98.3 %)     0.0234 um (-98.3 %)
=============  ========================  ========  ===========  ========================  ==================

On the springs plant every preset is scanned in one window (``scan.settle_s`` =
:data:`SPRINGS_SETTLE_S`, 1.0 s; each preset's own rule would start it 0.69-0.98 s after the
acceleration, and an earlier window holds more of the acceleration's transient, which is what
sets the window's error there).
On the stage and the current loop "designed" + filter is the lowest. On the springs plant it is
not: the best "designed" there, the joint problem under a 6 dB / 25 deg reserve (0.0234 um with
either filter set; under the default reserve "filt." 0.0286 um), is 1.4 times rigid-body's
0.0167 um and 3 times auto's 0.0077 um. The window prediction ranks those loops lower too: from
the joint run's reference scan it predicts rigid-body and auto with their filters at 0.01674 and
0.007695 um, what their own scans measure to four digits. So the limit is the tuning's local
optimum and the PID-and-low-pass structure against their lead and observer, not the prediction and
not the rows. Under the default reserve (9 dB / 40 deg) the rule's feasible starts end at a 6.5 Hz
crossover, and rigid-body's and auto's unfiltered loops break it (GM 8.1 and 8.5 dB). The window
objective runs IPOPT from the reference scan's own controllers too (the integral-gain answer), and
they are a candidate themselves: from there the default-reserve joint answer went from 0.048 to
0.033 um and "filt." from 0.380 to 0.0286 um (on the stage "filt." from 0.498 to 0.353 um). The
default-reserve answers keep slow closed-loop poles (joint -0.013 1/s, "filt." -0.14 1/s; the 6 dB /
25 deg joint answer -5.9 1/s; rigid-body -5.0, auto -17).
The window objective's prediction is the FMU's scan where it matters: with the damped transform
(:mod:`casapeak.controllers.designed_window`) and the tuned window scanned (the reference scan's
settle time kept), the joint answer of a 6 dB / 25 deg run was predicted at 2.323 um without its
filter and 1.2422 um with it and measured at 2.3233 and 1.2424 um; a zero-padded transform had
predicted a slow answer at 0.101 um that measured 0.782 um, and a window moved by the crossover
rule had measured 1.55 um for 2.32 um predicted (the earlier table's springs rows rested on both).
"left": ``controllers.designed_window_lines = "left"``, the lines the peak filters take afterwards
(the design stage's filter frequencies, found in the reference record) left out of the window
objective and its criterion. "filt.": ``"filtered"``, the window predicted with a nominal peak
filter at the line in the loop (rho 0.3, eta 1e-9; the rows still hold for the loop without it, as
the design stage's pre-condition asks). "joint": ``"joint"``, the peak filters' rho tuned in the
controllers' own IPOPT problem with the paper's circle (20) and the Gershgorin band (21) on the loop
with them too; the design stage then designs its own filters on those controllers as for every
preset, and the verification scans both sets on the FMU: on the springs plant the joint filter
gives 0.0344 um against the design stage's 0.0326 um on the same controllers (6 dB / 25 deg: 0.0234
um both; (20) and (21) hold on the dense grid); on the stage both sets are the same filter (6.66
Hz, rho 1.0, the bound (23)) and measure the same 0.353 um.
f_c is the crossover with the filter (the design stage's dense check). (*) run by hand with
``controllers.designed_objective = "window"`` and the ``designed_window_lines`` value on the stage's
configuration (not in :data:`PRESETS`: about 2 min each here); the kept run's predicted unfiltered
error, 0.87941 um, is the measured 0.87940 um.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The springs plant's settle time, s: every preset scanned in the same window (:func:`_configs`).
SPRINGS_SETTLE_S = 1.0

#: Per plant, the runs: (label, preset, extra lines of the [controllers] table).
PRESETS = {"stage": (("stage-default", "stage-default", ""), ("auto", "auto", ""), ("designed", "designed", "")),
           "current_loop": (("rigid-body", "rigid-body", ""), ("auto", "auto", ""), ("designed", "designed", "")),
           "springs": (("rigid-body", "rigid-body", ""), ("auto", "auto", ""), ("designed", "designed", ""),
                       # the default reserve (40 deg) holds the crossover at 6.3 Hz, just above the 5 Hz line
                       ("designed 6 dB/25 deg", "designed", "designed_reserve = [6.0, 25.0, 6.0]"),
                       ("designed window", "designed", 'designed_objective = "window"'),
                       ("designed 6 dB/25 deg window", "designed",
                        'designed_reserve = [6.0, 25.0, 6.0]\ndesigned_objective = "window"'),
                       ("designed window, lines left", "designed",
                        'designed_objective = "window"\ndesigned_window_lines = "left"'),
                       ("designed window, filtered", "designed",
                        'designed_objective = "window"\ndesigned_window_lines = "filtered"'),
                       ("designed window, joint", "designed",
                        'designed_objective = "window"\ndesigned_window_lines = "joint"'),
                       ("designed 6 dB/25 deg window, joint", "designed",
                        'designed_reserve = [6.0, 25.0, 6.0]\ndesigned_objective = "window"\n'
                        'designed_window_lines = "joint"'))}


def build_current_loop(folder: Path, inductance_h: float = 2e-3, resistance_ohm: float = 1.0) -> Path:
    """A current loop ``L di/dt = V - R i`` as an FMI 3.0 ME FMU (input ``V`` in V, output ``i`` in A).

    Parameters
    ----------
    folder : Path
        Where the FMU is written.
    inductance_h, resistance_ohm : float
        ``L`` (H) and ``R`` (ohm): the plant's pole at ``R / (2 pi L)`` Hz.
    """
    import casadi as ca
    import fmpy

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "current_loop.fmu"
    if target.is_file():
        return target
    dae = ca.DaeBuilder("current_loop")
    i = dae.add("i", "output", "continuous", dict(unit="A", description="coil current"))
    v = dae.add("V", "input", dict(unit="V", description="coil voltage"))
    L = dae.add("L_H", "parameter", "tunable", dict(start=inductance_h))
    R = dae.add("R_ohm", "parameter", "tunable", dict(start=resistance_ohm))
    dae.eq(dae.der(i), (v - R * i) / L)
    headers = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    with contextlib.chdir(folder):
        files = dae.export_fmu(dict(no_warning=True))
        files = dae.compile_fmu(files, dict(include_dirs=[headers]))
        out = dae.pack_fmu(files, dict(path="current_loop.fmu"))
    return folder / Path(out).name


def _run(args, log):
    t = time.perf_counter()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "casapeak.cli", *args], capture_output=True, text=True, env=env)
    log(f"  exit {proc.returncode} in {time.perf_counter() - t:.1f} s")
    return proc


def _configs(out: Path) -> dict[str, str]:
    """Each plant's configuration text (its preset replaced per run)."""
    out.mkdir(parents=True, exist_ok=True)
    paper = (REPO / "studies" / "paper.toml").read_text()
    stage = paper.replace('"../fmus/stage6dof.fmu"', json.dumps(str(REPO / "fmus" / "stage6dof.fmu")))
    texts = {"stage": stage}
    for name, fmu, pair, scan in (("current_loop", build_current_loop(out / "fmus"), "V:i", "i"),
                                  ("springs", REPO / "fmus" / "twomass_fmi2.fmu", "F:x_load", "x_load")):
        path = out / f"{name}_init.toml"
        proc = _run(["init", str(path), "--fmu", str(fmu), "--pair", pair, "--scan", scan, "--force"], print)
        if proc.returncode != 0:
            raise RuntimeError(f"casapeak init failed for {fmu}: {proc.stderr[-2000:]}")
        text = path.read_text()
        if name == "springs":
            # one window for every preset: each preset's own rule (settle_s = "auto", from its
            # crossover) starts it 0.69-0.98 s after the acceleration there, and an earlier window
            # holds more of the acceleration's transient
            text, n = re.subn(r'(?m)^settle_s = "auto"$', f"settle_s = {SPRINGS_SETTLE_S}", text)
            if n != 1:
                raise RuntimeError("the springs configuration has no scan.settle_s line")
        texts[name] = text
    return texts


def _with_preset(text: str, preset: str, extra: str = "") -> str:
    for key in (ln.split("=")[0].strip() for ln in extra.splitlines() if "=" in ln):
        # a key the configuration already has (casapeak init writes every default) is replaced:
        # a one-line value or an array over several lines (as casapeak init writes lists)
        text = re.sub(rf"(?m)^{re.escape(key)} = (?:\[[^\]]*\]|[^\n]*)\n", "", text)
    line = f'preset = "{preset}"' + (f"\n{extra}" if extra else "")
    new, n = re.subn(r'(?m)^preset = "[^"]*"', line, text, count=1)
    if n != 1:
        raise RuntimeError("the configuration has no controllers.preset line")
    return new


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def _row(folder: Path, plant: str, preset: str, proc) -> dict:
    row = {"plant": plant, "preset": preset, "exit_code": proc.returncode, "folder": str(folder)}
    ctrl, design = _load(folder / "controllers.json"), _load(folder / "design.json")
    ver, verdict = _load(folder / "verification.json"), _load(folder / "verdict.json")
    if ctrl is None:
        row["status"] = "failed in the controllers stage"
        row["reason"] = (proc.stderr.strip().splitlines() or [""])[-1][:400]
        return row
    row["unfiltered_margins"] = ctrl.get("margins")
    row["closed_loop_stable"] = ctrl.get("closed_loop_stable")
    if design is None:
        row["status"] = "failed before the design's end"
        row["reason"] = (proc.stderr.strip().splitlines() or [""])[-1][:400]
        return row
    axis = next(iter(design["axes"]))
    row["axis"] = axis
    row["filters"] = design.get("filters", {}).get(axis)
    row["alpha"] = (design["axes"][axis].get("agreement") or {}).get("alpha_nlp")
    dense = (design.get("dense_check") or {})
    drow = (dense.get("axes") or {}).get(axis) or {}
    m = drow.get("margins") or {}
    row.update(dense_holds=dense.get("holds"), circle_margin=(drow.get("circle") or {}).get("margin"),
               gershgorin_margin=(drow.get("gershgorin") or {}).get("margin"),
               crossover_hz=m.get("crossover_hz"), gm_up_db=m.get("upper_gain_margin_db"),
               gm_down_db=m.get("lower_gain_margin_db"), pm_deg=m.get("phase_margin_deg"))
    if ver and "axes" in ver and axis in ver["axes"]:
        v = ver["axes"][axis]
        row.update(p2p_without=v.get("p2p_without"), p2p_with=v.get("p2p_with"), change_percent=v.get("change_percent"),
                   source=ver.get("source", "fmu"))
        joint = (ver.get("joint_filters") or {}).get(axis)
        if joint:   # the peak filters tuned in the controllers' own problem, scanned too
            row["joint"] = {k: joint.get(k) for k in ("p2p_with", "change_percent", "filters", "lower", "not_run")}
    row["verdict"] = (verdict or {}).get("status")
    row["status"] = "completed"
    return row


def _fmt(v, spec=".3g"):
    return "-" if v is None else (format(v, spec) if isinstance(v, (int, float)) else str(v))


def _joint_cell(joint) -> str:
    if not joint:
        return "-"
    if joint.get("p2p_with") is None:
        return f"not run: {(joint.get('not_run') or '')[:80]}"
    return f"{_fmt(joint['p2p_with'])} ({_fmt(joint.get('change_percent'), '.1f')} %, lower: {joint.get('lower')})"


def markdown(rows) -> str:
    """The side-by-side table (one line per plant and preset) and the stage's six axes."""
    lines = ["| plant | preset | f_c [Hz] | GM up [dB] | GM down [dB] | PM [deg] | circle margin | alpha | "
             "p2p without | p2p with (FMU) | change | verdict | joint filters (FMU) |", "|" + "---|" * 13]
    for r in rows:
        if r.get("status") != "completed":
            lines.append(f"| {r['plant']} | {r['preset']} | {r.get('status')}: {r.get('reason', '')} |" + " |" * 10)
            continue
        lines.append(f"| {r['plant']} | {r['preset']} | {_fmt(r['crossover_hz'], '.1f')} | {_fmt(r['gm_up_db'], '.2f')} | "
                     f"{_fmt(r['gm_down_db'], '.2f')} | {_fmt(r['pm_deg'], '.1f')} | {_fmt(r['circle_margin'])} | "
                     f"{_fmt(r['alpha'])} | {_fmt(r.get('p2p_without'))} | {_fmt(r.get('p2p_with'))} | "
                     f"{_fmt(r.get('change_percent'), '.1f')} % | {r.get('verdict')} | {_joint_cell(r.get('joint'))} |")
    lines += ["", "Loops with the peak filter (dense grid, `design.json`); errors measured on the FMU "
              "(`verification.json`). The peak filters are designed by the design stage on each preset's "
              "controllers; with `designed_window_lines = \"joint\"` the controllers' own problem tunes its "
              "peak filters too, and the last column is those scanned on the FMU in place of the design "
              "stage's.", "",
              "Shipped stage, every axis without filter (controllers stage): f_c [Hz] / GM [dB] / PM [deg]", "",
              "| preset | " + " | ".join(("x", "y", "theta_z", "z", "theta_x", "theta_y")) + " |", "|---|" + "---|" * 6]
    for r in rows:
        if r["plant"] == "stage" and r.get("unfiltered_margins"):
            um = r["unfiltered_margins"]
            lines.append(f"| {r['preset']} | " + " | ".join(
                f"{um[a]['crossover_hz']:.1f} / {um[a]['gain_margin_db']:.2f} / {um[a]['phase_margin_deg']:.1f}"
                for a in ("x", "y", "theta_z", "z", "theta_x", "theta_y")) + " |")
    return "\n".join(lines) + "\n"


def run(out: Path, plants=None, log=print) -> list[dict]:
    """Every plant with every preset (module docstring); returns the rows and writes the tables.

    Parameters
    ----------
    out : Path
        The study's folder.
    plants : sequence of str, optional
        A subset of ``("stage", "current_loop", "springs")``.
    log : callable(str)
        Progress lines.
    """
    out = Path(out)
    texts = _configs(out)
    rows = []
    for plant in plants or PRESETS:
        for label, preset, extra in PRESETS[plant]:
            stem = f"{plant}_" + re.sub(r"[^A-Za-z0-9_-]+", "_", label)
            folder, cfg = out / stem, out / f"{stem}.toml"
            cfg.write_text(_with_preset(texts[plant], preset, extra))
            log(f"{plant} with {label}")
            proc = _run(["design", str(cfg), "--out", str(folder)], log)
            rows.append(_row(folder, plant, label, proc))
    (out / "whole_loop.json").write_text(json.dumps(rows, indent=1, default=str))
    (out / "whole_loop.md").write_text(markdown(rows))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/whole_loop", help="the study's folder")
    ap.add_argument("--plants", nargs="*", choices=tuple(PRESETS), help="a subset of the plants")
    a = ap.parse_args(argv)
    rows = run(Path(a.out), a.plants)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
