"""Measured data instead of an FMU: the plant FRD, the scan's error records and the fixed controllers
from files (the paper's own workflow: a measured FRD and measured errors, paper Sec. 3-4).

File formats
------------
Plant (or controller) FRD, :func:`load_frd`:

- casapeak ``.npz`` (:meth:`casapeak.frd.FRD.save`);
- python-control FRD data ``.npz``: ``omega`` (rad/s, ``(n_freq,)``) and ``fresp`` (complex,
  ``(n_out, n_in, n_freq)``), optional ``inputs`` / ``outputs`` name arrays; a ``control.FRD``
  object goes through :func:`frd_from_control`;
- ``.csv``: one header line (``#`` comment lines before it are skipped), then one row per
  frequency. Column ``freq_hz`` (Hz, strictly increasing); per element ``<output>/<input>``
  either ``<output>/<input>_re`` and ``..._im``, or a magnitude ``..._mag_db`` (dB) or
  ``..._mag`` (absolute) with ``..._phase_deg`` (deg). E.g.::

      freq_hz,x/F_x_re,x/F_x_im,x/F_y_mag_db,x/F_y_phase_deg,...

  Outputs and inputs come in the order they first appear; every (output, input) element must
  be there.

Error records, :func:`load_error_records`: ``.csv`` with a column ``t_s`` (s, uniform steps)
and one column per axis (units of the axis: m, rad), or ``.npz`` with ``t_s`` ``(n,)``,
``error`` ``(n_axes, n)``, ``axes`` ``(n_axes,)`` and optionally ``t_window_s`` ``(2,)`` (the
constant-velocity window).

Controllers, :func:`controllers_from_spec`: per axis ``{"num": [...], "den": [...]}``
(continuous, powers of ``s``), ``{"num", "den", "sample_rate_hz"}`` (discrete, powers of
``z``) or ``{"frd": "path"}`` (a measured SISO controller FRD); or ``{"frd": "path"}`` for all
axes at once (a diagonal n x n FRD).

Every problem (NaN/inf, unsorted or duplicate frequencies, shapes, missing columns, non-uniform
time steps, unknown axes) is a :class:`~casapeak.exceptions.MeasuredDataError` naming the file
and the row, column or key; all problems of a file are listed at once.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from casapeak.controllers.axis import AxisController, ControllerSet
from casapeak.controllers.blocks import TransferFunction
from casapeak.exceptions import CasapeakError, MeasuredDataError
from casapeak.frd import FRD, FRD_FILE_VERSION

__all__ = ["ErrorRecords", "MeasuredInputs", "load_frd", "frd_from_control", "load_error_records",
           "controllers_from_spec", "load_measured_inputs", "write_frd_csv", "write_error_records_npz",
           "ELEMENT_SUFFIXES"]

logger = logging.getLogger(__name__)

#: Column suffixes of a CSV element, in pairs.
ELEMENT_SUFFIXES = ("_re", "_im", "_mag_db", "_mag", "_phase_deg")

#: Relative spread of the time steps tolerated as "uniform" (float rounding of t = k dt).
UNIFORM_STEP_RTOL = 1e-6


@dataclass
class ErrorRecords:
    """Error records of a scan.

    Attributes
    ----------
    t_s : ndarray (n,)
        Uniform time base, s.
    error : ndarray (n_axes, n)
        Error per axis (units of the axis).
    axes : tuple of str
    t_window_s : (float, float) or None
        The constant-velocity window, s, when the file gives it.
    source : str
        The file.
    """

    t_s: np.ndarray
    error: np.ndarray
    axes: tuple
    t_window_s: tuple | None = None
    source: str = ""

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / float(self.t_s[1] - self.t_s[0])


# --- checks shared by the loaders ------------------------------------------------------------------
def _fail(path, problems: list[str], what: str) -> None:
    if problems:
        raise MeasuredDataError(f"{path}: cannot use this {what} file", problems)


def _check_frequencies(freq, where: str, unit: str, row_offset: int | None = None) -> list[str]:
    """Problems of a frequency vector: NaN/inf, <= 0, unsorted, duplicates (with the file line or array index)."""
    problems = []
    f = np.asarray(freq, dtype=float)

    def loc(k):
        return f"line {k + row_offset}" if row_offset is not None else f"index {k}"

    bad = np.nonzero(~np.isfinite(f))[0]
    if bad.size:
        problems.append(f"{where}: {bad.size} NaN/inf frequencies, first at {loc(int(bad[0]))}")
        return problems
    nonpos = np.nonzero(f <= 0)[0]
    if nonpos.size:
        problems.append(f"{where}: frequencies must be > 0 {unit}; {loc(int(nonpos[0]))} has {f[nonpos[0]]:g}")
    d = np.diff(f)
    dup = np.nonzero(d == 0)[0]
    if dup.size:
        k = int(dup[0])
        problems.append(f"{where}: duplicate frequency {f[k]:g} {unit} at {loc(k)} and {loc(k + 1)} "
                        f"({dup.size} duplicates); expected strictly increasing")
    down = np.nonzero(d < 0)[0]
    if down.size:
        k = int(down[0])
        problems.append(f"{where}: frequencies not sorted: {f[k]:g} {unit} at {loc(k)} is followed by "
                        f"{f[k + 1]:g} at {loc(k + 1)}; expected strictly increasing")
    return problems


def _check_finite(values, where: str, index_names) -> list[str]:
    v = np.asarray(values)
    bad = ~np.isfinite(v)
    if not bad.any():
        return []
    first = tuple(int(i[0]) for i in np.nonzero(bad))
    return [f"{where}: {int(bad.sum())} NaN/inf values, first at " +
            ", ".join(f"{n} {i}" for n, i in zip(index_names, first))]


# --- FRD -----------------------------------------------------------------------------------------
def _select(frd: FRD, path, inputs, outputs) -> FRD:
    problems = []
    for names, have, what in ((outputs, frd.outputs, "output"), (inputs, frd.inputs, "input")):
        if names is not None:
            missing = [n for n in names if n not in have]
            if missing:
                problems.append(f"unknown {what} names {missing}; the file has {list(have)}")
    _fail(path, problems, "FRD")
    if inputs is None and outputs is None:
        return frd
    return frd.select(outputs=outputs, inputs=inputs)


def _frd_from_arrays(path, omega, resp, inputs_in_file, outputs_in_file, metadata) -> FRD:
    problems = _check_frequencies(omega, "omega", "rad/s")
    resp = np.asarray(resp)
    if resp.ndim == 1:
        resp = resp[None, None, :]
    if resp.ndim != 3 or resp.shape[-1] != np.size(omega):
        problems.append(f"response: shape {resp.shape} does not fit (n_out, n_in, n_freq={np.size(omega)})")
    else:
        problems += _check_finite(resp, "response", ("output", "input", "frequency index"))
        for names, n, what in ((outputs_in_file, resp.shape[0], "outputs"), (inputs_in_file, resp.shape[1], "inputs")):
            if names is not None and len(names) != n:
                problems.append(f"{what}: {len(names)} names {list(names)} for {n} {what}")
    _fail(path, problems, "FRD")
    return FRD(omega, resp, inputs_in_file, outputs_in_file, metadata)


def _load_npz_frd(path: Path) -> FRD:
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "format_version" in files and "omega_rad_s" in files:
                version = int(z["format_version"])
                if version != FRD_FILE_VERSION:
                    _fail(path, [f"casapeak FRD file version {version}; this casapeak reads {FRD_FILE_VERSION}"],
                          "FRD")
                omega = z["omega_rad_s"]
                resp = z["response_real"] + 1j * z["response_imag"]
                ins = [str(s) for s in z["inputs"]]
                outs = [str(s) for s in z["outputs"]]
                return _frd_from_arrays(path, omega, resp, ins, outs, {"source": str(path), "format": "casapeak"})
            if {"omega", "fresp"} <= files:
                ins = [str(s) for s in z["inputs"]] if "inputs" in files else None
                outs = [str(s) for s in z["outputs"]] if "outputs" in files else None
                return _frd_from_arrays(path, z["omega"], z["fresp"], ins, outs,
                                        {"source": str(path), "format": "python-control"})
            _fail(path, [f"arrays {sorted(files)} are neither a casapeak FRD (format_version, omega_rad_s, "
                         "response_real, response_imag, inputs, outputs) nor python-control FRD data "
                         "(omega, fresp)"], "FRD")
    except (OSError, ValueError, KeyError) as err:
        if isinstance(err, CasapeakError):
            raise
        raise MeasuredDataError(f"{path}: not a readable .npz file: {err}") from err
    raise AssertionError("unreachable")


def _read_csv(path: Path) -> tuple[list[str], list[list[str]], int]:
    """Header, rows and the 1-based line number of the first data row."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise MeasuredDataError(f"{path}: cannot read the CSV file: {err}") from err
    lines = text.splitlines()
    k = 0
    while k < len(lines) and (not lines[k].strip() or lines[k].lstrip().startswith("#")):
        k += 1
    if k == len(lines):
        raise MeasuredDataError(f"{path}: no header line (only comments or empty)")
    reader = csv.reader(lines[k:])
    header = [h.strip() for h in next(reader)]
    rows = [r for r in reader if any(c.strip() for c in r)]
    return header, rows, k + 2


def _parse_numbers(path, header, rows, first_line) -> tuple[np.ndarray, list[str]]:
    problems = []
    data = np.full((len(rows), len(header)), np.nan)
    for r, row in enumerate(rows):
        if len(row) != len(header):
            problems.append(f"line {first_line + r}: {len(row)} values for {len(header)} columns")
            continue
        for c, cell in enumerate(row):
            try:
                data[r, c] = float(cell)
            except ValueError:
                problems.append(f"line {first_line + r}, column {header[c]!r}: {cell.strip()!r} is not a number")
        if len(problems) > 20:
            problems.append("... (more)")
            break
    return data, problems


def _csv_numbers(path, header: list[str], rows: list[list[str]], first_line: int, problems: list[str],
                 what: str) -> np.ndarray:
    """The data rows as numbers ``(n_rows, n_columns)``, or MeasuredDataError.

    ``problems`` found in the header so far, no data rows, and then cells that are not numbers
    are each reported at once (``what`` names the file kind in the message).
    """
    if not rows:
        problems.append("no data rows")
    _fail(path, problems, what)
    data, problems = _parse_numbers(path, header, rows, first_line)
    _fail(path, problems, what)
    return data


def _split_element(column: str):
    for suffix in sorted(ELEMENT_SUFFIXES, key=len, reverse=True):
        if column.endswith(suffix):
            element = column[: -len(suffix)]
            if element.count("/") == 1 and all(element.split("/")):
                return tuple(element.split("/")), suffix
    return None, None


def _load_csv_frd(path: Path) -> FRD:
    header, rows, first_line = _read_csv(path)
    problems = []
    if "freq_hz" not in header:
        problems.append(f"no column 'freq_hz' (Hz); columns found: {header}")
    elements: dict[tuple[str, str], dict[str, int]] = {}
    unknown = []
    for c, name in enumerate(header):
        if name == "freq_hz":
            continue
        el, suffix = _split_element(name)
        if el is None:
            unknown.append(name)
            continue
        if suffix in elements.setdefault(el, {}):
            problems.append(f"column {name!r} appears twice")
        elements[el][suffix] = c
    if unknown:
        problems.append(f"columns {unknown} are not '<output>/<input>' + one of {list(ELEMENT_SUFFIXES)} "
                        "(e.g. 'x/F_x_re')")
    outputs = list(dict.fromkeys(o for o, _ in elements))
    inputs = list(dict.fromkeys(i for _, i in elements))
    expected_hint = "either _re and _im, or _mag_db (or _mag) and _phase_deg"
    for o in outputs:
        for i in inputs:
            have = elements.get((o, i))
            if have is None:
                problems.append(f"element {o}/{i} is missing: expected columns {o}/{i}_re, {o}/{i}_im "
                                f"(or {o}/{i}_mag_db, {o}/{i}_phase_deg)")
                continue
            keys = set(have)
            if keys not in ({"_re", "_im"}, {"_mag_db", "_phase_deg"}, {"_mag", "_phase_deg"}):
                problems.append(f"element {o}/{i} has columns {sorted(o + '/' + i + k for k in keys)}; "
                                f"expected {expected_hint}")
    if not elements and "freq_hz" in header:
        problems.append(f"no element columns; columns found: {header}; expected e.g. freq_hz, x/F_x_re, x/F_x_im")
    data = _csv_numbers(path, header, rows, first_line, problems, "FRD CSV")
    f = data[:, header.index("freq_hz")]
    problems = _check_frequencies(f, "column 'freq_hz'", "Hz", row_offset=first_line)
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = (int(v[0]) for v in np.nonzero(bad))
        problems.append(f"{int(bad.sum())} NaN/inf values, first at line {first_line + r}, column {header[c]!r}")
    _fail(path, problems, "FRD CSV")
    resp = np.zeros((len(outputs), len(inputs), f.size), dtype=complex)
    for a, o in enumerate(outputs):
        for b, i in enumerate(inputs):
            cols = elements[(o, i)]
            if "_re" in cols:
                resp[a, b] = data[:, cols["_re"]] + 1j * data[:, cols["_im"]]
            else:
                mag = 10 ** (data[:, cols["_mag_db"]] / 20.0) if "_mag_db" in cols else data[:, cols["_mag"]]
                resp[a, b] = mag * np.exp(1j * np.radians(data[:, cols["_phase_deg"]]))
    return FRD(2 * np.pi * f, resp, inputs, outputs, {"source": str(path), "format": "csv"})


def load_frd(path, inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None) -> FRD:
    """Read a measured FRD (plant or controller) from a casapeak ``.npz``, python-control FRD data
    ``.npz`` or ``.csv`` (see the module docstring for the layouts).

    Parameters
    ----------
    path : path
    inputs, outputs : sequence of str, optional
        Select and order these inputs / outputs (names as in the file).

    Returns
    -------
    FRD

    Raises
    ------
    MeasuredDataError
        Every problem of the file, with its location.
    """
    path = Path(path)
    if not path.is_file():
        raise MeasuredDataError(f"{path}: no such FRD file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        frd = _load_npz_frd(path)
    elif suffix == ".csv":
        frd = _load_csv_frd(path)
    else:
        raise MeasuredDataError(f"{path}: unknown FRD file type {suffix!r}; expected .npz or .csv")
    return _select(frd, path, inputs, outputs)


def frd_from_control(obj, inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None) -> FRD:
    """A casapeak FRD from a python-control ``FRD`` object (its ``omega`` and ``fresp``, its names).

    Parameters
    ----------
    obj : control.FrequencyResponseData
        omega in rad/s, response ``(n_outputs, n_inputs, n_freq)``, labelled inputs and outputs.
    inputs, outputs : sequence of str, optional
        Select and order the channels by label (default: all, in the object's order).
    """
    where = f"python-control {type(obj).__name__}"
    try:
        omega = np.asarray(obj.omega, dtype=float)
        # python-control >= 0.10 names the data ``frdata`` (``fresp`` is deprecated there)
        data = getattr(obj, "frdata", None)
        resp = np.asarray(obj.fresp if data is None else data, dtype=complex)
        ins, outs = list(obj.input_labels), list(obj.output_labels)
    except AttributeError as err:
        raise MeasuredDataError(f"{where}: not a python-control FRD ({err})") from None
    frd = _frd_from_arrays(where, omega, resp, ins, outs, {"source": where, "format": "python-control"})
    return _select(frd, where, inputs, outputs)


def write_frd_csv(frd: FRD, path, form: str = "re_im", header_comment: str | None = None) -> Path:
    """Write ``frd`` in the CSV layout :func:`load_frd` reads (``form`` ``'re_im'`` or ``'mag_db_phase'``).

    Values are written with 17 significant digits, so a float64 FRD reads back bit for bit
    (``re_im``) or to rounding (``mag_db_phase``).

    Parameters
    ----------
    frd : FRD
        The response to write; its frequencies go out in Hz (column ``freq_hz``).
    path : str or PathLike
        Target ``.csv`` file (written atomically).
    form : str
        ``'re_im'`` (columns ``o/i_re``, ``o/i_im``) or ``'mag_db_phase'`` (``o/i_mag_db`` in dB,
        ``o/i_phase_deg`` in deg).
    header_comment : str, optional
        Written before the header, each line behind ``#``.
    """
    if form not in ("re_im", "mag_db_phase"):
        raise MeasuredDataError(f"write_frd_csv: form must be 're_im' or 'mag_db_phase'; got {form!r}")
    path = Path(path)
    cols, data = ["freq_hz"], [frd.freq_hz]
    for a, o in enumerate(frd.outputs):
        for b, i in enumerate(frd.inputs):
            h = frd.response[a, b]
            if form == "re_im":
                cols += [f"{o}/{i}_re", f"{o}/{i}_im"]
                data += [h.real, h.imag]
            else:
                cols += [f"{o}/{i}_mag_db", f"{o}/{i}_phase_deg"]
                data += [20 * np.log10(np.abs(h)), np.degrees(np.angle(h))]
    table = np.column_stack(data)
    lines = [] if header_comment is None else [f"# {line}" for line in header_comment.splitlines()]
    lines.append(",".join(cols))
    lines += [",".join(f"{v:.17g}" for v in row) for row in table]
    from casapeak.atomic import atomic_write_text

    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


# --- error records -------------------------------------------------------------------------------
def _check_time(t, where: str, row_offset: int | None) -> list[str]:
    def loc(k):
        return f"line {k + row_offset}" if row_offset is not None else f"index {k}"

    problems = []
    bad = np.nonzero(~np.isfinite(t))[0]
    if bad.size:
        return [f"{where}: NaN/inf times, first at {loc(int(bad[0]))}"]
    if t.size < 8:
        return [f"{where}: {t.size} samples; need at least 8"]
    dt = np.diff(t)
    k = np.nonzero(dt <= 0)[0]
    if k.size:
        problems.append(f"{where}: times must be strictly increasing; {loc(int(k[0]))} has {t[k[0]]:.9g} s, "
                        f"{loc(int(k[0]) + 1)} has {t[k[0] + 1]:.9g} s")
        return problems
    step = np.median(dt)
    off = np.nonzero(np.abs(dt - step) > UNIFORM_STEP_RTOL * step)[0]
    if off.size:
        j = int(off[0])
        problems.append(f"{where}: time steps are not uniform: the step is {step:.9g} s but {loc(j)} to "
                        f"{loc(j + 1)} is {dt[j]:.9g} s ({off.size} such steps); resample onto a uniform time base")
    return problems


def load_error_records(path, axes: Sequence[str] | None = None) -> ErrorRecords:
    """Read error records from ``.csv`` (``t_s`` + one column per axis) or ``.npz`` (``t_s``, ``error``,
    ``axes``, optional ``t_window_s``).

    Parameters
    ----------
    path : path
    axes : sequence of str, optional
        Select and order these axes (default: all, in the file's order).

    Returns
    -------
    ErrorRecords

    Raises
    ------
    MeasuredDataError
    """
    path = Path(path)
    if not path.is_file():
        raise MeasuredDataError(f"{path}: no such error-records file")
    suffix = path.suffix.lower()
    problems: list[str] = []
    window = None
    if suffix == ".csv":
        header, rows, first_line = _read_csv(path)
        if "t_s" not in header:
            _fail(path, [f"no column 't_s' (time, s); columns found: {header}; expected t_s and one column per "
                         "axis"], "error-records CSV")
        names = [h for h in header if h != "t_s"]
        if not names:
            problems.append(f"no axis columns next to 't_s'; columns found: {header}")
        if len(set(names)) != len(names):
            problems.append(f"axis columns repeat: {names}")
        data = _csv_numbers(path, header, rows, first_line, problems, "error-records CSV")
        t = data[:, header.index("t_s")]
        e = np.array([data[:, header.index(n)] for n in names])
        problems = _check_time(t, "column 't_s'", first_line)
        bad = ~np.isfinite(e)
        if bad.any():
            a, r = (int(v[0]) for v in np.nonzero(bad))
            problems.append(f"{int(bad.sum())} NaN/inf errors, first at line {first_line + r}, column {names[a]!r}")
    elif suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in ("t_s", "error", "axes") if k not in z.files]
                if missing:
                    _fail(path, [f"arrays {missing} missing; found {sorted(z.files)}; expected t_s (n,), error "
                                 "(n_axes, n), axes (n_axes,) and optionally t_window_s (2,)"], "error-records")
                t = np.asarray(z["t_s"], dtype=float)
                e = np.asarray(z["error"], dtype=float)
                names = [str(s) for s in np.atleast_1d(z["axes"])]
                if "t_window_s" in z.files:
                    window = tuple(float(v) for v in np.asarray(z["t_window_s"], dtype=float).ravel())
        except (OSError, ValueError) as err:
            if isinstance(err, CasapeakError):
                raise
            raise MeasuredDataError(f"{path}: not a readable .npz file: {err}") from err
        if e.ndim == 1:
            e = e[None, :]
        if t.ndim != 1 or e.ndim != 2 or e.shape[1] != t.size:
            problems.append(f"shapes do not fit: t_s {t.shape}, error {e.shape}; expected t_s (n,), error (n_axes, n)")
        elif e.shape[0] != len(names):
            problems.append(f"{len(names)} axis names {names} for {e.shape[0]} error rows")
        else:
            problems += _check_time(t, "t_s", None)
            problems += _check_finite(e, "error", ("axis", "sample"))
        if window is not None and (len(window) != 2 or not all(math.isfinite(v) for v in window)
                                   or not window[0] < window[1]):
            problems.append(f"t_window_s must be (start, end) with start < end; got {window}")
    else:
        raise MeasuredDataError(f"{path}: unknown error-records file type {suffix!r}; expected .csv or .npz")
    if axes is not None:
        unknown = [a for a in axes if a not in names]
        if unknown:
            problems.append(f"unknown axes {unknown}; the file has {names}")
    _fail(path, problems, "error-records")
    order = list(axes) if axes is not None else names
    idx = [names.index(a) for a in order]
    return ErrorRecords(t, e[idx], tuple(order), window, str(path))


def write_error_records_npz(records: ErrorRecords, path) -> Path:
    """Write records in the ``.npz`` layout :func:`load_error_records` reads (float64, atomically).

    Parameters
    ----------
    records : ErrorRecords
        Times (s), errors ``(n_axes, n_t)`` in the outputs' units, axis names and the optional
        window (s).
    path : str or PathLike
        Target ``.npz`` file.
    """
    from casapeak.atomic import atomic_save_npz

    arrays = {"t_s": np.asarray(records.t_s, dtype=float), "error": np.asarray(records.error, dtype=float),
              "axes": np.array(records.axes)}
    if records.t_window_s is not None:
        arrays["t_window_s"] = np.asarray(records.t_window_s, dtype=float)
    return atomic_save_npz(path, **arrays)


# --- controllers -----------------------------------------------------------------------------------
def _coefficients(value, where: str, problems: list[str]):
    if not isinstance(value, (list, tuple)) or not value:
        problems.append(f"{where} must be a non-empty list of numbers; got {value!r:.60}")
        return None
    out = []
    for k, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            problems.append(f"{where}[{k}] must be a finite number; got {v!r}")
            return None
        out.append(float(v))
    return out


def controllers_from_spec(spec: Mapping, axes: Sequence[str], base_dir=None,
                          where: str = "controllers") -> ControllerSet | FRD:
    """The fixed controllers from a configuration table (see the module docstring).

    Parameters
    ----------
    spec : mapping
        ``{axis: {"num": [...], "den": [...]} | {"num", "den", "sample_rate_hz"} | {"frd": path}}``,
        or ``{"frd": path}`` for a diagonal controller FRD of all axes.
    axes : sequence of str
        The axes, in loop order; ``spec`` must name each exactly once.
    base_dir : path, optional
        Folder relative FRD paths are resolved against (e.g. the config file's).
    where : str, optional
        The table's key in messages (a study configuration's is ``controllers.coefficients``).

    Returns
    -------
    ControllerSet
        When every axis is given by coefficients.
    FRD
        Diagonal n x n (inputs ``e_<axis>``, outputs ``u_<axis>``) on the controller file's grid,
        when any axis (or all) is given as an FRD file.

    Raises
    ------
    MeasuredDataError
        Every problem, with its key (``<where>.<axis>.den``).
    """
    axes = tuple(axes)
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    if not isinstance(spec, Mapping):
        raise MeasuredDataError(f"{where}: expected a table of axes; got {type(spec).__name__}")

    def resolve(p):
        p = Path(p)
        return p if p.is_absolute() else base / p

    if set(spec) == {"frd"}:
        frd = load_frd(resolve(spec["frd"]))
        return _diagonal_controller_frd(frd, axes, f"{where}.frd")
    problems = []
    unknown = [k for k in spec if k not in axes]
    missing = [a for a in axes if a not in spec]
    if unknown:
        problems.append(f"{where}: unknown axes {unknown}; the axes are {list(axes)}")
    if missing:
        problems.append(f"{where}: no controller for axes {missing}")
    blocks: dict[str, TransferFunction] = {}
    frds: dict[str, FRD] = {}
    for a in axes:
        if spec.get(a) is not None:
            _axis_controller(spec[a], f"{where}.{a}", resolve, blocks, frds, a, problems)
    if problems:
        raise MeasuredDataError("the controllers cannot be built", problems)
    if not frds:
        return ControllerSet({a: AxisController(a, [blocks[a]]) for a in axes}, axes)
    return _controllers_on_the_frd_grid(axes, blocks, frds, where)


def _axis_controller(entry, key: str, resolve, blocks: dict, frds: dict, axis: str, problems: list[str]) -> None:
    """One axis's entry of the controllers table: an FRD file (into ``frds``) or the coefficients of
    a continuous or discrete transfer function (into ``blocks``); what is wrong goes to ``problems``."""
    if not isinstance(entry, Mapping):
        problems.append(f"{key}: expected a table with num/den (and sample_rate_hz) or frd; got {entry!r:.60}")
        return
    keys = set(entry)
    if keys == {"frd"}:
        try:
            frds[axis] = load_frd(resolve(entry["frd"]))
        except MeasuredDataError as err:
            problems.append(f"{key}.frd: {err}")
        return
    if keys not in ({"num", "den"}, {"num", "den", "sample_rate_hz"}):
        problems.append(f"{key}: keys {sorted(keys)}; expected num and den (continuous), num, den and "
                        "sample_rate_hz (discrete), or frd")
        return
    num = _coefficients(entry["num"], f"{key}.num", problems)
    den = _coefficients(entry["den"], f"{key}.den", problems)
    fs = entry.get("sample_rate_hz")
    if fs is not None and (isinstance(fs, bool) or not isinstance(fs, (int, float)) or not fs > 0
                           or not math.isfinite(fs)):
        problems.append(f"{key}.sample_rate_hz must be a number > 0 (Hz); got {fs!r}")
        return
    if num is None or den is None:
        return
    try:
        blocks[axis] = TransferFunction(num, den, fs)
    except CasapeakError as err:
        problems.append(f"{key}: {err}")


def _controllers_on_the_frd_grid(axes, blocks: dict, frds: dict, where: str) -> FRD:
    """At least one measured controller: every axis on that file's grid (the transfer functions
    evaluated there) as one diagonal FRD; MeasuredDataError for a file that is not 1x1 or whose
    grid differs from the others'."""
    omega = next(iter(frds.values())).omega
    rows, problems = [], []
    for a in axes:
        if a in frds:
            f = frds[a]
            if f.shape != (1, 1):
                problems.append(f"{where}.{a}.frd: a per-axis controller FRD must be 1x1; got {f.shape}")
                continue
            if f.omega.shape != omega.shape or not np.allclose(f.omega, omega, rtol=1e-12, atol=0):
                problems.append(f"{where}.{a}.frd: its grid differs from the other controller files' "
                                f"({f.n_freq} points against {omega.size})")
                continue
            rows.append(f.response[0, 0])
        else:
            rows.append(blocks[a].frequency_response(omega))
    if problems:
        raise MeasuredDataError("the controllers cannot be built", problems)
    return FRD.diagonal(omega, np.array(rows), [f"e_{a}" for a in axes], [f"u_{a}" for a in axes],
                        metadata={"kind": "controllers", "source": "measured"})


def _diagonal_controller_frd(frd: FRD, axes, key: str) -> FRD:
    n = len(axes)
    problems = []
    if frd.shape != (n, n):
        problems.append(f"{key}: the controller FRD is {frd.shape[0]}x{frd.shape[1]}; the {n} axes {list(axes)} "
                        f"need {n}x{n}")
    else:
        off = frd.response * (1 - np.eye(n))[:, :, None]
        if np.any(off != 0):
            problems.append(f"{key}: the controller FRD has off-diagonal elements; decentralised controllers "
                            "(C = diag(C_i)) are expected")
    if problems:
        raise MeasuredDataError(f"{frd.metadata.get('source', key)}: cannot use this controller FRD", problems)
    return FRD.diagonal(frd.omega, frd.diagonal_elements(), [f"e_{a}" for a in axes], [f"u_{a}" for a in axes],
                        metadata={"kind": "controllers", "source": frd.metadata.get("source", key)})


# --- the study's measured inputs, from its configuration tables ------------------------------------
@dataclass
class MeasuredInputs:
    """What a study from measured data starts from: the plant FRD, the error records, the controllers.

    Attributes
    ----------
    plant : FRD
        The measured plant, with its loop delay; omega in rad/s.
    records : ErrorRecords
        The measured tracking-error records of the scan.
    controllers : ControllerSet or FRD
        The fixed controllers, as blocks or as a diagonal FRD.
    t_window_s : (float, float)
        The constant-velocity window (start, end), s.
    """

    plant: FRD
    records: ErrorRecords
    controllers: ControllerSet | FRD
    t_window_s: tuple

    @property
    def controller_frd(self) -> FRD:
        """The controllers as a diagonal FRD on the plant's grid."""
        if isinstance(self.controllers, FRD):
            return self.controllers
        return self.controllers.frd(self.plant.omega)


def load_measured_inputs(plant: Mapping, scan: Mapping, controllers: Mapping, base_dir=None) -> MeasuredInputs:
    """Read the files a measured-data study names (the tables of ``studies/measured_data.toml``).

    Parameters
    ----------
    plant : mapping
        ``frd`` (path), optional ``inputs``, ``outputs`` (select and order).
    scan : mapping
        ``error_records`` (path), optional ``constant_velocity_window_s`` ``[start, end]`` (s;
        default: the file's ``t_window_s``).
    controllers : mapping
        ``coefficients`` (the table of :func:`controllers_from_spec`), or ``frd`` (path).
    base_dir : path, optional
        Folder relative paths are resolved against (the config file's).

    Raises
    ------
    MeasuredDataError
        A missing key, a bad file, records whose axes are not the plant's outputs.
    """
    base = Path(base_dir) if base_dir is not None else Path.cwd()

    def resolve(p):
        p = Path(str(p))
        return p if p.is_absolute() else base / p

    problems = []
    if "frd" not in plant:
        problems.append("plant.frd: the measured plant FRD file is missing")
    if "error_records" not in scan:
        problems.append("scan.error_records: the error-records file is missing")
    if "coefficients" not in controllers and "frd" not in controllers:
        problems.append("controllers: give controllers.coefficients (per-axis num/den) or controllers.frd")
    if problems:
        raise MeasuredDataError("the measured-data configuration is incomplete", problems)
    P = load_frd(resolve(plant["frd"]), plant.get("inputs"), plant.get("outputs"))
    if P.shape[0] != P.shape[1]:
        raise MeasuredDataError(f"{plant['frd']}: the plant FRD is {P.shape[0]}x{P.shape[1]}; the loop needs one "
                                "input per output (select them with plant.inputs / plant.outputs)")
    axes = list(P.outputs)
    rec = load_error_records(resolve(scan["error_records"]), axes)
    window = scan.get("constant_velocity_window_s", rec.t_window_s)
    if window is None:
        raise MeasuredDataError(f"{scan['error_records']}: no constant-velocity window; give "
                                "scan.constant_velocity_window_s = [start, end] (s)")
    window = tuple(float(v) for v in window)
    if not (len(window) == 2 and window[0] < window[1] and window[0] >= rec.t_s[0] and window[1] <= rec.t_s[-1]):
        raise MeasuredDataError(f"scan.constant_velocity_window_s = {list(window)} must be [start, end] inside the "
                                f"records [{rec.t_s[0]:.6g}, {rec.t_s[-1]:.6g}] s")
    spec = {"frd": controllers["frd"]} if "frd" in controllers else controllers["coefficients"]
    C = controllers_from_spec(spec, axes, base)
    if isinstance(C, FRD) and (C.omega.shape != P.omega.shape or not np.allclose(C.omega, P.omega, rtol=1e-9)):
        raise MeasuredDataError("the controller FRD's grid differs from the plant FRD's; measure both on one grid")
    return MeasuredInputs(P, rec, C, window)
