"""Export a stage run as a measured data set: the design's inputs as files, no FMU needed to use them.

From a results folder of ``casapeak design`` (e.g. ``casapeak design studies/paper.toml --out R``)
this writes, into ``out_dir``:

- ``stage_plant.csv``: the n x n plant FRD the design used (with the loop delay), in the CSV
  layout of :func:`casapeak.measured.load_frd` (``freq_hz``, ``<output>/<input>_re``, ``_im``;
  17 significant digits, so float64 reads back bit for bit);
- ``stage_scan_errors.npz``: the scan's error records (with the scan's noise) over the
  constant-velocity window plus ``margin_s`` on each side, float64, with the window
  (:func:`casapeak.measured.load_error_records`);

and ``config_path``, a study config that designs from these files: the run's design, solver and
output settings, and the run's fixed controllers as transfer-function coefficients per axis
(:meth:`AxisController.coefficients`, continuous, powers of ``s``).

Run: ``python -m studies.export_measured R`` (``--out-dir``, ``--config``; defaults
``studies/data`` and ``studies/measured_data.toml``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tomllib
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.controllers import ControllerSet, default_stage_controllers
from casapeak.exceptions import ResultsError
from casapeak.frd import FRD
from casapeak.measured import ErrorRecords, write_error_records_npz, write_frd_csv

__all__ = ["run", "PLANT_FILE", "ERRORS_FILE"]

logger = logging.getLogger(__name__)

PLANT_FILE = "stage_plant.csv"
ERRORS_FILE = "stage_scan_errors.npz"

#: Design keys copied from the run's config (everything but the FRD source, which is the file).
DESIGN_KEYS = ("axes", "gain_margin_db", "phase_margin_deg", "gershgorin_band", "peak_frequency_hz", "harmonics",
               "spectrum_mapping", "rho_min", "eta_max", "rho_start", "eta_start", "alpha_min", "alpha_max",
               "tolerance", "widen_bracket", "tie_break")


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.floating)):
        return repr(float(value)) if isinstance(value, (float, np.floating)) else repr(int(value))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _load(folder: Path, stage: str):
    try:
        summary = json.loads((folder / f"{stage}.json").read_text())
        with np.load(folder / f"{stage}.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise ResultsError(f"{folder}: cannot read the {stage!r} stage ({err}); run `casapeak design` into this "
                           "folder first") from err
    return summary, arrays


def _controllers(folder: Path, config: dict, summary: dict, C_run: FRD) -> ControllerSet:
    """The run's fixed controllers as blocks (its description when stored, else its preset rebuilt)."""
    if "description" in summary:
        cs = ControllerSet.from_description(summary["description"])
    elif config.get("controllers", {}).get("preset", "stage-default") == "stage-default":
        cs = default_stage_controllers(config.get("plant", {}).get("parameters", {}))
    else:
        raise ResultsError(f"{folder}: controllers preset {config['controllers']['preset']!r} has no stored "
                           "description to export coefficients from")
    rebuilt = cs.frequency_responses(C_run.omega)
    stored = C_run.diagonal_elements()
    err = float(np.max(np.abs(rebuilt - stored) / np.abs(stored)))
    if err > 1e-9:
        raise ResultsError(f"{folder}: the rebuilt controllers differ from the run's by {err:.3g} (relative); the "
                           "results folder was made with other controllers")
    return cs


def run(results_dir, out_dir="studies/data", config_path="studies/measured_data.toml", margin_s: float = 0.05,
        log=logger.info) -> dict:
    """Write the data set and its study config from a results folder; returns what was written.

    Parameters
    ----------
    results_dir : path
        A folder written by ``casapeak design`` with the plant, controllers and scan stages.
    out_dir : path
        Folder for the data files.
    config_path : path
        The study config to write; its file paths are relative to its own folder.
    margin_s : float
        Records kept on each side of the constant-velocity window, s.

    Returns
    -------
    dict
        ``plant`` (FRD), ``records`` (ErrorRecords), ``controllers`` (ControllerSet),
        ``files`` (paths written).
    """
    folder = Path(results_dir)
    try:
        config = tomllib.loads((folder / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ResultsError(f"{folder}: no readable config.toml ({err})") from err
    _, plant = _load(folder, "plant")
    P = FRD(plant["P_omega"], plant["P_re"] + 1j * plant["P_im"], [str(s) for s in plant["P_inputs"]],
            [str(s) for s in plant["P_outputs"]])
    c_summary, c_arrays = _load(folder, "controllers")
    C_run = FRD(c_arrays["C_omega"], c_arrays["C_re"] + 1j * c_arrays["C_im"])
    cs = _controllers(folder, config, c_summary, C_run)
    scan_summary, scan = _load(folder, "scan")
    t0, t1 = (float(v) for v in scan_summary["constant_velocity_window_s"])
    t = scan["t_s"]
    keep = (t >= t0 - margin_s) & (t <= t1 + margin_s)
    records = ErrorRecords(t[keep], scan["error"][:, keep], tuple(scan_summary["axes"]), (t0, t1))
    if tuple(records.axes) != tuple(P.outputs):
        raise ResultsError(f"{folder}: the scan's axes {list(records.axes)} are not the plant's outputs "
                           f"{list(P.outputs)}")

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config_path = Path(config_path)
    source = f"exported by studies/export_measured.py from a run of {Path(config['plant']['fmu']).name}"
    plant_file = write_frd_csv(P, out / PLANT_FILE, header_comment=(
        f"Plant FRD {P.shape[0]}x{P.shape[1]} with the loop delay, {source}\n"
        "freq_hz in Hz; <output>/<input>_re and _im: real and imaginary parts (output units per input unit)"))
    errors_file = write_error_records_npz(records, out / ERRORS_FILE)

    base = config_path.resolve().parent

    def relative(p: Path) -> str:
        try:
            return str(p.resolve().relative_to(base))
        except ValueError:
            return str(p.resolve())

    fs = float(config.get("controllers", {}).get("sample_rate_hz", 10_000.0))
    design = config.get("design", {})
    lines = [
        "# The paper's workflow from measured data, without an FMU: the plant FRD, the scan's error records",
        "# and the fixed controllers as transfer-function coefficients (continuous, powers of s).",
        f"# {source}; regenerate with `python -m studies.export_measured RESULTS_FOLDER`.",
        "# The design grid is the FRD file's; stages that need an FMU are not run (\"from data\").",
        "",
        "[plant]",
        'source = "measured"',
        f"frd = {_toml(relative(plant_file))}",
        f"inputs = {_toml(list(P.inputs))}",
        f"outputs = {_toml(list(P.outputs))}",
        "",
        "[scan]",
        'source = "measured"',
        f"error_records = {_toml(relative(errors_file))}",
        f"constant_velocity_window_s = {_toml([t0, t1])}",
        "",
        "[identification]",
        "enabled = false",
        "",
        "[controllers]",
        'preset = "coefficients"',
        f"sample_rate_hz = {_toml(fs)}",
        "",
    ]
    for a in cs.axis_order:
        num, den = cs[a].coefficients()
        lines += [f"[controllers.coefficients.{a}]", f"num = {_toml(list(num))}", f"den = {_toml(list(den))}", ""]
    lines += ["[design]", 'frd_source = "measured"']
    lines += [f"{k} = {_toml(design[k])}" for k in DESIGN_KEYS if k in design]
    lines += ["", "[solvers]"]
    lines += [f"{k} = {_toml(v)}" for k, v in config.get("solvers", {}).items()]
    lines += ["", "[output]", 'folder = "results/measured_data"', 'report = "html"', "progress = true", ""]
    atomic_write_text(config_path, "\n".join(lines))
    log(f"wrote {plant_file} ({plant_file.stat().st_size / 1e6:.2f} MB), {errors_file} "
        f"({errors_file.stat().st_size / 1e6:.2f} MB), {config_path}")
    return {"plant": P, "records": records, "controllers": cs, "files": [plant_file, errors_file, config_path]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", help="results folder of `casapeak design`")
    parser.add_argument("--out-dir", default="studies/data")
    parser.add_argument("--config", default="studies/measured_data.toml")
    parser.add_argument("--margin-s", type=float, default=0.05)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    run(args.results, args.out_dir, args.config, args.margin_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
