"""``casapeak export``: a finished study's filters (or ``C_i F_i``) in the formats a motion controller takes.

:func:`export_results` reads the results folder (``design.json``'s filters, the controllers
stage's description, the design export's grid), discretises each designed axis
(:mod:`casapeak.export.sections`), chooses a realisation that holds the filter in the asked
precision or refuses (:mod:`casapeak.export.accuracy`), writes the asked formats and the fixed
controllers as transfer functions and state space (``controllers.json``,
:mod:`casapeak.export.controllers`, whenever the controllers stage has their blocks), and verifies the
export (:mod:`casapeak.export.verify`): (20)-(22) with the exported response and, at the study's
own loop rate, the nonlinear scan with the exported coefficients. ``export.json`` holds every
number, ``export.md`` says it in words.
"""

from __future__ import annotations

import json
import logging
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.exceptions import ResultsError, SpecificationError
from casapeak.export.accuracy import MAX_ERROR_DB, MAX_ERROR_DEG, Accuracy, choose_realisation
from casapeak.export.realisation import Realisation
from casapeak.export.sections import SecondOrderSections, filter_sections, loop_sections
from casapeak.strict_json import dumps

__all__ = ["FORMATS", "WHAT", "VERIFY_WITHIN_POINTS", "AxisExport", "ExportResult", "export_results",
           "load_results"]

logger = logging.getLogger(__name__)

FORMATS = ("sos", "json", "csv", "c", "fmu", "mat")
WHAT = ("filter", "loop")
#: The scanned axis's change with the exported filter must lie this close to the verification stage's (points).
VERIFY_WITHIN_POINTS = 0.5


@dataclass
class AxisExport:
    """One axis's export.

    Attributes
    ----------
    params : list of dict
        The designed filters ``[{freq_hz, rho, eta}]``.
    sections : SecondOrderSections
        The exact discretisation (double).
    realisation : Realisation
        What the C code and the FMU run.
    accuracy : Accuracy
        Its numbers.
    tried : list of Accuracy
        The numbers of every structure measured (the refused ones first).
    """

    params: list
    sections: SecondOrderSections
    realisation: Realisation
    accuracy: Accuracy
    tried: list = field(default_factory=list)

    def scipy_sos(self) -> np.ndarray:
        """The exact sections for ``scipy.signal.sosfilt`` (gain folded in)."""
        return self.sections.scipy_sos()

    def to_transfer_function(self):
        """The exact discretisation as ``control.TransferFunction(num, den, dt)``."""
        return self.sections.to_transfer_function()


@dataclass
class ExportResult:
    """What :func:`export_results` wrote and measured.

    Attributes
    ----------
    folder : Path
    axes : dict axis -> AxisExport
    files : list of Path
    summary : dict
        The content of ``export.json``.
    """

    folder: Path
    axes: dict
    files: list
    summary: dict

    def summary_text(self) -> str:
        """A few lines for the command line."""
        s = self.summary
        lines = [f"export: {s['what']} of {', '.join(s['axes'])} at {s['sample_rate_hz']:g} Hz, precision "
                 f"{s['precision']}, into {self.folder}"]
        for a, e in s["axes"].items():
            acc = e["accuracy"]
            lines.append(f"  {a}: {acc['structure']}/{acc['precision']}, error on the design grid "
                         f"{acc['error_db']:.3g} dB / {acc['error_deg']:.3g} deg (exact discretisation "
                         f"{acc['exact_error_db']:.3g} dB / {acc['exact_error_deg']:.3g} deg), arithmetic error "
                         f"{acc['time_error']:.3g} of the output's peak (stated bound {acc['time_error_bound']:.2g})")
            rc = e.get("conditions")
            if rc:
                lines.append(f"  {a}: (20)-(22) with the exported response: "
                             + ", ".join(f"{k} {m:+.3g} @ {f:.4g} Hz" for k, (m, f) in rc["worst"].items())
                             + f"; (22) holds up to alpha {rc['alpha_certified']:.6g} (designed {rc['alpha']:.6g}, "
                               f"ratio 1 {rc['alpha_ratio'] - 1:+.2g})")
        v = s.get("plant")
        if v and v.get("axes"):
            for a in s["axes"]:
                r = v["axes"][a]
                ok = v.get("within", {}).get(a)
                lines.append(f"  {a} on the plant: change {r['change_percent']:+.2f} % (verification stage "
                             f"{r['design_change_percent']:+.2f} %, {r['difference_points']:+.3g} points: "
                             + ("within" if ok else "NOT within") + f" {VERIFY_WITHIN_POINTS:g} points)")
        elif v:
            lines.append(f"  plant: {v['note']}")
        lines.append("  files: " + ", ".join(p.name for p in self.files))
        return "\n".join(lines)


def load_results(folder) -> dict:
    """What the export reads from a finished results folder.

    Parameters
    ----------
    folder : path
        A results folder of ``casapeak design`` (its design, controllers stage and ``design_export``).

    Returns
    -------
    dict
        ``config``, ``filters`` (axis -> [{freq_hz, rho, eta}]), ``controllers`` (ControllerSet or
        None), ``preset`` and ``tuning`` (controllers.json's), ``design_folder``, ``omega`` (rad/s),
        ``arrays`` (the design export's).
    """
    from casapeak import config as config_io
    from casapeak.design.export import load_design
    from casapeak.results import read_manifest

    folder = Path(folder)
    manifest = read_manifest(folder)
    missing = [s for s in ("controllers", "design") if s not in manifest.get("stages", {})]
    if missing:
        raise ResultsError(f"{folder}: the stages {missing} are not complete; run 'casapeak design' to the end first")
    try:
        config = config_io.validate(tomllib.loads((folder / "config.toml").read_text()))
        design = json.loads((folder / "design.json").read_text())
        ctrl = json.loads((folder / "controllers.json").read_text())
    except (OSError, ValueError) as err:
        raise ResultsError(f"{folder}: cannot read its config.toml, design.json or controllers.json: {err}") from err
    filters = design.get("filters") or {}
    if not filters:
        raise ResultsError(f"{folder}/design.json has no designed filters to export")
    controllers = None
    if "description" in ctrl:
        from casapeak.controllers import ControllerSet

        controllers = ControllerSet.from_description(ctrl["description"])
    _, arrays = load_design(folder / "design_export")
    return {"config": config, "filters": filters, "controllers": controllers, "design_folder": folder / "design_export",
            "preset": ctrl.get("preset"), "tuning": ctrl.get("tuning"),
            "omega": np.asarray(arrays["omega_rad_s"], dtype=float), "arrays": arrays, "manifest": manifest}


def _parse_formats(formats) -> list[str]:
    items = [f.strip() for f in (formats.split(",") if isinstance(formats, str) else formats) if f.strip()]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise SpecificationError(f"formats {bad or items}: expected a comma-separated list of {list(FORMATS)}")
    return list(dict.fromkeys(items))


def _continuous(params, controller, what):
    from casapeak.controllers import PeakFilter

    pfs = [PeakFilter(p["freq_hz"], p["rho"], p["eta"]) for p in params]

    def response(omega):
        h = np.ones(np.shape(omega), dtype=complex)
        for f in pfs:
            h = h * f.frequency_response(omega)
        return h * controller.frequency_response(omega) if what == "loop" else h

    return response


def _markdown(summary: dict) -> str:
    s = summary
    out = [f"# Exported {s['what']} of {', '.join(s['axes'])}", "",
           f"Sample rate {s['sample_rate_hz']:g} Hz, precision {s['precision']}, from `{s['results']}`.", "",
           "| axis | structure | error dB | error deg | exact discretisation dB / deg | gain at f0 (designed / exact / "
           "exported) dB | largest pole radius - 1 | arithmetic error (of peak) | stated bound |",
           "|---|---|---|---|---|---|---|---|---|"]
    for a, e in s["axes"].items():
        acc = e["accuracy"]
        g = "; ".join(f"{d['continuous']:.4g} / {d['exact']:.4g} / {d['realised']:.4g}" for d in acc["gain_at_f0_db"])
        out.append(f"| {a} | {acc['structure']}/{acc['precision']} | {acc['error_db']:.3g} | {acc['error_deg']:.3g} | "
                   f"{acc['exact_error_db']:.3g} / {acc['exact_error_deg']:.3g} | {g} | {acc['max_pole_radius'] - 1:+.3g} "
                   f"| {acc['time_error']:.3g} | {acc['time_error_bound']:.2g} |")
    out += ["", "Refused structures (the numbers that refused them):", ""]
    refused = [(a, t) for a, e in s["axes"].items() for t in e["tried"] if not t["holds"]]
    out += [f"- {a}: {t['structure']}/{t['precision']}: {'; '.join(t['reasons'])}" for a, t in refused] or ["- none"]
    out += ["", "## Conditions (20)-(22) with the exported response", "",
            "| axis | condition | margin exported | at Hz | margin designed | at Hz |", "|---|---|---|---|---|---|"]
    for a, e in s["axes"].items():
        rc = e.get("conditions")
        if rc:
            for k, (m, f) in rc["worst"].items():
                md, fd = rc["designed"]["worst"][k]
                out.append(f"| {a} | {k} | {m:+.4g} | {f:.4g} | {md:+.4g} | {fd:.4g} |")
        if rc:
            out.append(f"| {a} | (22): largest alpha | {rc['alpha_certified']:.6g} | | {rc['alpha']:.6g} (design) | |")
    out += ["", "## On the plant", ""]
    v = s.get("plant") or {}
    if v.get("axes"):
        out += ["| axis | p2p without | p2p with exported | change % | verification stage % | difference (points) |",
                "|---|---|---|---|---|---|"]
        for a, r in v["axes"].items():
            out.append(f"| {a} | {r['p2p_without']:.4g} | {r['p2p_with']:.4g} | {r['change_percent']:+.2f} | "
                       f"{r['design_change_percent']:+.2f} | {r['difference_points']:+.3g} |")
    out += ["", v.get("note", "not scanned"), ""]
    return "\n".join(out)


def export_results(results, out, *, sample_rate_hz: float | None = None, formats=("sos", "json", "c"),
                   precision: str = "double", what: str = "filter", structure: str = "auto",
                   max_error_db: float = MAX_ERROR_DB, max_error_deg: float = MAX_ERROR_DEG,
                   verify: bool = True) -> ExportResult:
    """Export the designed filters of ``results`` into ``out`` (module docstring).

    Parameters
    ----------
    results : path
        A finished results folder of ``casapeak design``.
    out : path
        The folder to write (created).
    sample_rate_hz : float, optional
        The controller's rate, Hz (default: the study's ``controllers.sample_rate_hz``).
    formats : str or sequence of str
        Any of :data:`FORMATS` (``"sos,json,c,fmu"``).
    precision : {'double', 'float', 'q31'}
        How the C code and the FMU store coefficients and compute.
    what : {'filter', 'loop'}
        The peak filters alone, or the whole discrete controller ``C_i F_i``.
    structure : {'auto', 'df2t', 'delta'}
        The realisation; ``'auto'`` takes the first that holds the filter.
    max_error_db, max_error_deg : float
        What the precision may add to the exact discretisation's response error (dB, degrees).
    verify : bool
        Re-check (20)-(22) and scan the plant with the exported coefficients.
    """
    if what not in WHAT:
        raise SpecificationError(f"--what {what!r}: expected one of {list(WHAT)}")
    fmts = _parse_formats(formats)
    src = load_results(results)
    fs = float(sample_rate_hz) if sample_rate_hz is not None else float(src["config"].controllers.sample_rate_hz)
    if what == "loop" and src["controllers"] is None:
        raise SpecificationError(f"{results}: its controllers are not blocks casapeak can discretise (no description "
                                 "in controllers.json); export the filters alone (--what filter)")
    omega = src["omega"]
    exported: dict[str, AxisExport] = {}
    for axis, params in src["filters"].items():
        ctrl = src["controllers"][axis] if what == "loop" else None
        sec = loop_sections(ctrl, params, fs, omega=omega) if what == "loop" else filter_sections(params, fs)
        label = f"axis {axis}'s " + ("controller and peak filters" if what == "loop" else "peak filters")
        r, acc, tried = choose_realisation(sec, _continuous(params, ctrl, what), omega, precision, structure,
                                           max_error_db=max_error_db, max_error_deg=max_error_deg, what=label)
        exported[axis] = AxisExport(list(params), sec, r, acc, tried)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ResultsError(f"cannot create the export folder {out}: {err.strerror or err}") from err
    files = _write_formats(out, fmts, exported, fs, what, precision, src)
    if src["controllers"] is not None:  # the fixed controllers as transfer functions and state space
        from casapeak.export.controllers import write_controllers

        files.append(write_controllers(out, src["controllers"], src.get("preset"), src.get("tuning")))
    summary = {"format": "casapeak-export-check", "results": str(Path(results)), "sample_rate_hz": fs, "what": what,
               "precision": precision, "formats": fmts,
               "tolerance": {"max_error_db": max_error_db, "max_error_deg": max_error_deg},
               "axes": {a: {"accuracy": e.accuracy.to_dict(), "tried": [t.to_dict() for t in e.tried]}
                        for a, e in exported.items()}}
    if verify:
        _verify(summary, exported, src, results, fs, what)
    files.append(atomic_write_text(out / "export.json", dumps(summary, indent=1)))
    files.append(atomic_write_text(out / "export.md", _markdown(summary)))
    return ExportResult(out, exported, files, summary)


def _verify(summary: dict, exported: dict, src: dict, results, fs: float, what: str) -> None:
    from casapeak.export.verify import ExportedSections, recheck_exported, split_loop, verify_exported_on_plant

    cond = recheck_exported(src["design_folder"], {a: e.realisation.frequency_response for a, e in exported.items()},
                            {a: what == "loop" for a in exported})
    for a, rc in cond.items():
        summary["axes"][a]["conditions"] = rc
    config = src["config"]
    study_fs = float(config.controllers.sample_rate_hz)
    measured = "measured" in (config.plant.source, config.scan.source)
    if "verification" not in src["manifest"]["stages"] or measured or not Path(config.plant.fmu).is_file():
        summary["plant"] = {"note": "not scanned: the study has no plant to run (measured data, no FMU file, or no "
                                    "verification stage)"}
        return
    if abs(fs - study_fs) > 1e-9 * study_fs:
        summary["plant"] = {"note": f"not scanned: the export runs at {fs:g} Hz, the study's loop at {study_fs:g} Hz"}
        return
    filters, controllers = {}, {}
    for a, e in exported.items():
        if what == "loop":
            c_part, f_part = split_loop(e.realisation, e.sections.filter_sections)
            controllers[a] = ExportedSections(c_part, f"axis {a}'s controller")
            filters[a] = [ExportedSections(f_part, f"axis {a}'s peak filters")]
        else:
            filters[a] = [ExportedSections(e.realisation, f"axis {a}'s peak filters")]
    plant = verify_exported_on_plant(results, config, filters, controllers or None)
    within = {a: (r["difference_points"] is not None and abs(r["difference_points"]) <= VERIFY_WITHIN_POINTS)
              for a, r in plant["axes"].items() if a in exported}
    plant["within_points"] = VERIFY_WITHIN_POINTS
    plant["within"] = within
    summary["plant"] = plant
    for a, ok in within.items():
        if not ok:
            logger.warning("axis %s: on the plant the exported filter changes the peak-to-peak error by %+.2f %%, "
                           "%+.3f points from the verification stage's %+.2f %% (more than %g points)", a,
                           plant["axes"][a]["change_percent"], plant["axes"][a]["difference_points"],
                           plant["axes"][a]["design_change_percent"], VERIFY_WITHIN_POINTS)


def _write_formats(out: Path, fmts, exported, fs, what, precision, src) -> list[Path]:
    from casapeak.export import writers

    files: list[Path] = []
    notes = {a: f"{e.sections.structure}, {e.sections.discretisation}; output within {e.accuracy.time_error_bound:.2g} "
                "of its peak from the exact sections in double (measured bound, white-noise reference signals)"
             for a, e in exported.items()}
    if "json" in fmts:
        files.append(writers.write_json(out / "filters.json", exported, fs, what, precision))
    if "sos" in fmts:
        files += writers.write_sos_text(out, exported)
    if "csv" in fmts:
        files.append(writers.write_csv(out / "sos.csv", exported))
    if "c" in fmts:
        from casapeak.export.ccode import HEADER_NAME, SOURCE_NAME, c_sources

        header, source = c_sources({a: e.realisation for a, e in exported.items()}, notes)
        files.append(atomic_write_text(out / HEADER_NAME, header))
        files.append(atomic_write_text(out / SOURCE_NAME, source))
    if "fmu" in fmts:
        from casapeak.export.fmu import MODEL_IDENTIFIER, build_fmu

        files.append(build_fmu(out / f"{MODEL_IDENTIFIER}.fmu", {a: e.realisation for a, e in exported.items()}, notes))
    if "mat" in fmts:
        files.append(writers.write_mat(out / "casapeak_export.mat", exported, fs, _frds(exported, src, what)))
    return files


def _frds(exported, src, what) -> dict:
    """Plant, controllers and loops on the design grid, for the ``.mat`` file."""
    arr, omega = src["arrays"], src["omega"]
    names = [str(n) for n in arr["axis_names"]]
    P = arr["plant0_re"] + 1j * arr["plant0_im"]
    C = arr["controllers0_re"] + 1j * arr["controllers0_im"]
    L = np.einsum("ijw,jkw->ikw", P, C)
    L_exp = L.copy()
    for a, e in exported.items():
        j = names.index(a)
        f_c = _continuous(e.params, None, "filter")(omega)
        f_x = e.realisation.frequency_response(omega)
        if what == "loop":
            f_x = f_x / C[j, j]
        L[:, j, :] = L[:, j, :] * f_c
        L_exp[:, j, :] = L_exp[:, j, :] * f_x
    return {"omega_rad_s": omega, "axis_names": np.array(names, dtype=str), "P": P, "C": C, "L": L,
            "L_exported": L_exp}
