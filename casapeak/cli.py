"""The ``casapeak`` command line.

Exit codes scripts can rely on (also listed by ``casapeak --help``):

===  =====================================================================
0    success
1    internal error (a bug: please report it with the traceback)
2    bad usage or configuration (the message lists every problem)
3    FMU problem (archive, model description, variables, crash, time-out)
4    design without a result: infeasible specification or solver failure
5    results folder cannot be written or read
130  interrupted (Ctrl-C); completed stages are kept and a re-run resumes
===  =====================================================================
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import textwrap
import unicodedata
from pathlib import Path

from casapeak import exceptions as ex

__all__ = ["main", "build_parser", "printable", "Terminated", "EXIT_OK", "EXIT_INTERNAL", "EXIT_USAGE", "EXIT_FMU",
           "EXIT_DESIGN", "EXIT_RESULTS", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_FMU, EXIT_DESIGN, EXIT_RESULTS, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 5, 130

EXIT_CODES_HELP = """exit codes:
  0    success
  1    internal error (a bug: report it with the traceback)
  2    bad usage or configuration (every problem is listed)
  3    FMU problem (archive, model description, variable names, crash, time-out)
  4    design without a result: infeasible specification or solver failure
  5    results folder cannot be written or read
  130  interrupted; completed stages are kept and a re-run resumes"""

EXAMPLES = """examples:
  casapeak info fmus/stage6dof.fmu
  casapeak frd fmus/stage6dof.fmu --inputs F_x F_y T_z F_z T_x T_y --out stage_frd.npz --plot stage_bode.png
  casapeak frd fmus/stage6dof.fmu --param mass_kg=30 --inputs F_x --outputs x --out x.npz
  casapeak frd plant.fmu --input torque=0.5 --out plant.npz
  casapeak init studies/my_study.toml
  casapeak init my.toml --fmu plant.fmu --pair u0:y0 --pair u1:y1 --scan y1
  casapeak design studies/paper.toml --out results/paper
  casapeak report results/paper --format both
  casapeak export results/paper --out E --format sos,json,c,fmu --precision float
  casapeak init fleet.toml --fleet && casapeak fleet fleet.toml --out results/fleet --workers 2"""


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: the manifest says "interrupted", workers end, folders go."""


def _on_sigterm(signum, frame):
    raise Terminated("terminated by SIGTERM")


def printable(text: str) -> str:
    """``text`` with control and bidirectional-format characters escaped (newlines and tabs
    kept), so that names from an FMU or a file cannot rewrite what the terminal shows.

    Parameters
    ----------
    text : str
        Text to show on the terminal; any other object is shown as its ``str``.

    Returns
    -------
    str
        The text, each control, format, surrogate, private-use, unassigned or line/paragraph
        separator character (other than newline and tab) replaced by its ``unicode_escape`` form.
    """
    out = []
    for ch in str(text):
        if ch in "\n\t" or unicodedata.category(ch) not in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"):
            out.append(ch)
        else:
            out.append(ch.encode("unicode_escape").decode("ascii"))
    return "".join(out)


#: Commands whose every input is checked before work starts (the configuration, the results
#: folder): a data, shape or grid error raised inside them comes from casapeak's own numbers.
CHECKED_INPUT_COMMANDS = ("design", "report")


def _error_code(err: BaseException, command: str | None = None) -> int:
    if ex.interrupted(err):
        return EXIT_INTERRUPTED
    if isinstance(err, ex.MeasuredDataError):  # a file the user gave: its message names the file, line and column
        return EXIT_USAGE
    if command in CHECKED_INPUT_COMMANDS and isinstance(err, (ex.DataError, ex.DimensionError, ex.GridError)):
        return EXIT_INTERNAL
    if isinstance(err, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if isinstance(err, ex.FMUError):
        return EXIT_FMU
    if isinstance(err, (ex.InfeasibleError, ex.SolverError, ex.InstabilityError)):
        return EXIT_DESIGN
    if isinstance(err, ex.ResultsError):
        return EXIT_RESULTS
    if isinstance(err, (ex.CasapeakError, FileNotFoundError)):
        return EXIT_USAGE
    if isinstance(err, OSError) and err.filename is not None:
        return EXIT_USAGE  # a path the command was given that the system cannot take (too long, a loop, ...)
    return EXIT_INTERNAL


def _path_error_text(err: OSError) -> str:
    """An OSError on a path in one line, the path shortened to its start and end past 200 characters."""
    name = str(err.filename)
    if len(name) > 200:
        name = f"{name[:100]}...{name[-60:]} ({len(name)} characters)"
    return f"cannot use the path {name!r}: {err.strerror or err}"


def _parse_assignments(items: list[str] | None, what: str) -> dict[str, float]:
    values = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            values[name.strip()] = float(value)
        except ValueError:
            raise ex.ConfigError(f"{what} {item!r}: expected NAME=NUMBER, e.g. mass_kg=30") from None
    return values


# --- commands ------------------------------------------------------------------------------------
def _archive_summary(info) -> str:
    """The archive check's findings, one per line (the description itself is shown above)."""
    lines = [
        "archive check:",
        f"  path            {info.path}",
        f"  sha256          {info.sha256}",
        f"  FMI version     {info.fmi_version}",
        f"  kinds           {', '.join(sorted(info.kinds))}",
        f"  identifiers     {', '.join(f'{k}: {v}' for k, v in sorted(info.model_identifiers.items()))}",
        f"  platforms       {', '.join(info.platforms) or '(none)'}",
        f"  binaries        {', '.join(f'{k}: {v}' for k, v in sorted(info.binaries.items()))}",
        f"  entries         {info.n_entries}",
        f"  unpacked bytes  {info.unpacked_bytes}",
        f"  variables       {len(info.description.variables)} ({len(info.description.states)} continuous states)",
    ]
    return "\n".join(lines)


def cmd_info(args) -> int:
    from casapeak.fmu import check_archive, load_fmu

    info = check_archive(args.fmu)
    model = load_fmu(args.fmu, isolated=not args.trusted, timeout_s=args.timeout_s,
                     memory_limit_bytes=_memory_limit_bytes(args))
    try:
        print(printable(model.describe()))
        print("\nProtections")
        width = max((len(p["name"]) for p in model.protections), default=0)
        for p in model.protections:
            print(printable(f"  {p['name']:<{width}}  {'active' if p['active'] else 'inactive':<9} {p['detail']}"))
    finally:
        model.close()
    if args.verbose:
        print("\n" + printable(_archive_summary(info)))
    return EXIT_OK


def _print_matrix(name: str, matrix, rows, columns) -> None:
    import numpy as np

    print(f"{name} ({matrix.shape[0]}x{matrix.shape[1]}), rows {list(rows)}, columns {list(columns)}:")
    if matrix.size:
        print("  " + np.array2string(matrix, precision=6, max_line_width=110).replace("\n", "\n  "))


def _write_state_space(path, lin) -> Path:
    """A linear model without inputs as .npz (A, B, C, D and the names): it has no FRD."""
    import io

    import numpy as np

    from casapeak.atomic import atomic_write_bytes

    path = Path(path)
    buf = io.BytesIO()
    np.savez(buf, A=lin.A, B=lin.B, C=lin.C, D=lin.D, states=np.array(lin.states, dtype=str),
             inputs=np.array(lin.inputs, dtype=str), outputs=np.array(lin.outputs, dtype=str),
             eigenvalues_real=lin.eigenvalues.real, eigenvalues_imag=lin.eigenvalues.imag)
    try:
        atomic_write_bytes(path, buf.getvalue())
    except OSError as err:
        raise ex.ResultsError(f"cannot write {path}: {err}") from None
    return path


#: Largest frequency grid of `casapeak frd` (a 6x6 FRD of 100000 points is ~60 MB).
MAX_FRD_POINTS = 100_000


def _check_frd_numbers(args) -> None:
    """Every number of `casapeak frd` inside its range before any work, all problems at once."""
    problems = []
    if not 2 <= args.n <= MAX_FRD_POINTS:
        problems.append(f"--n: expected a value in [2, {MAX_FRD_POINTS}], got {args.n}")
    for flag, value in (("--f-min-hz", args.f_min_hz), ("--f-max-hz", args.f_max_hz)):
        if not (value > 0 and value < float("inf")):
            problems.append(f"{flag}: expected a positive finite frequency in Hz, got {value!r}")
    if problems:
        raise ex.ConfigError("casapeak frd: numbers out of range", problems)


def _memory_limit_bytes(args) -> int:
    from casapeak.fmu.worker import DEFAULT_MEMORY_LIMIT_BYTES

    mib = getattr(args, "memory_limit_mib", None)
    return DEFAULT_MEMORY_LIMIT_BYTES if mib is None else int(mib * 2**20)


def cmd_frd(args) -> int:
    from casapeak.fmu import load_fmu
    from casapeak.fmu.conformance import default_channels
    from casapeak.frd import paper_grid_rad_s

    _check_frd_numbers(args)
    omega = paper_grid_rad_s(args.n, args.f_min_hz, args.f_max_hz)  # bad grids fail before the FMU runs
    model = load_fmu(args.fmu, isolated=not args.trusted, timeout_s=args.timeout_s,
                     memory_limit_bytes=_memory_limit_bytes(args))
    with model:  # the worker and its folder end here, on every exit path
        own_inputs, own_outputs = default_channels(args.fmu)
        inputs = own_inputs if args.inputs is None else args.inputs
        outputs = own_outputs if args.outputs is None else args.outputs
        lin = model.linearise(inputs=inputs, outputs=outputs,
                              parameters=_parse_assignments(args.param, "--param"),
                              states=_parse_assignments(args.state, "--state") or None,
                              input_values=_parse_assignments(args.input, "--input") or None, method=args.method)
    if lin.crosscheck:
        print("directional derivatives against finite differences: largest relative difference "
              f"{lin.crosscheck['max_rel']:.3g}")
    if not lin.inputs:
        # no inputs, no frequency response: the model is its A (and C), reported with its eigenvalues
        print(f"{args.fmu}: the linear model has no inputs, so it has no frequency response; "
              f"it is dx/dt = A x, y = C x")
        _print_matrix("A (1/s)", lin.A, lin.states, lin.states)
        _print_matrix("C", lin.C, lin.outputs, lin.states)
        eig = lin.eigenvalues
        print("eigenvalues of A (1/s): " + ", ".join(f"{complex(e).real:.6g}{complex(e).imag:+.6g}j"
                                                       if abs(complex(e).imag) > 0 else f"{complex(e).real:.6g}"
                                                       for e in eig))
        print(f"wrote {_write_state_space(args.out, lin)} (A, B, C, D and the eigenvalues)")
        return EXIT_OK
    from casapeak.loop import LOOP_DELAY_S

    # the study's plant FRD carries the loop delay; so does this one unless told otherwise
    frd = lin.to_frd(omega, input_delay_s=LOOP_DELAY_S if args.delay_s is None else args.delay_s)
    path = frd.save(args.out)
    print(f"wrote {path}: {frd}")
    if args.plot:
        from casapeak.report.plots import bode_matrix

        print(f"wrote {bode_matrix(args.plot, frd)}")
    return EXIT_OK


def cmd_init(args) -> int:
    from casapeak.atomic import atomic_write_text
    from casapeak.config import default_config, dumps, validate

    path = Path(args.path)
    if path.exists() and not args.force:
        raise ex.ConfigError(f"{path} exists; use --force to replace it")
    if getattr(args, "fleet", False):
        if args.fmu is not None or args.pair or args.scan:
            raise ex.ConfigError("--fleet writes the shipped stage's fleet; it does not take --fmu, --pair or --scan")
        from casapeak.fleet.shipped import shipped_fleet_text

        atomic_write_text(path, shipped_fleet_text())
        print(f"wrote {path} (a fleet of the shipped stage: run it with 'casapeak fleet {path} --out DIR')")
        return EXIT_OK
    if args.fmu is None:
        if args.pair or args.scan:
            raise ex.ConfigError("--pair and --scan need --fmu FMU")
        raw = default_config()  # a plain dict, edited before it is written
        # the shipped stage by absolute path, results next to the file: it runs from any folder
        raw["plant"]["fmu"] = str(Path(__file__).resolve().parents[1] / "fmus" / "stage6dof.fmu")
        raw["output"]["folder"] = str(path.resolve().parent / "results" / path.stem)
        config = validate(raw, source=str(path))
        header = "# casapeak design study; defaults are the paper's x-axis case\n"
    else:
        import json

        from casapeak.fmu_config import init_for_fmu

        config, notes = init_for_fmu(args.fmu, path, pairs=args.pair, scan=args.scan)
        # names from the FMU are JSON-quoted in the notes: no newline can end a comment early
        header = "".join(f"# {printable(line)}\n" for line in
                         [f"casapeak design study for {json.dumps(Path(args.fmu).name)}, scanned output "
                          f"{json.dumps(config.scan.axis)}", *notes])
    atomic_write_text(path, header + dumps(config))
    print(f"wrote {path}")
    return EXIT_OK


def _measured_data_problems(config) -> list[str]:
    """Every problem of the data files and coefficient tables a valid configuration names: the
    measured plant FRD, the error records (with their constant-velocity window) and the controllers
    given as coefficients or FRD files, each read as the design reads it."""
    from casapeak.measured import controllers_from_spec, load_error_records, load_frd

    plant, scan, ctrl = config.plant, config.scan, config.controllers
    problems: list[str] = []

    def attempt(key, read):
        try:
            return read()
        except ex.MeasuredDataError as err:
            problems.append(f"{key}: {err}")
        return None

    if plant.source == "measured":
        attempt("plant.frd", lambda: load_frd(plant.frd, inputs=list(plant.inputs), outputs=list(plant.outputs)))
    if scan.source == "measured":
        rec = attempt("scan.error_records", lambda: load_error_records(scan.error_records, list(plant.outputs)))
        if rec is not None:
            window = tuple(float(v) for v in scan.constant_velocity_window_s) or rec.t_window_s
            if window is None:
                problems.append(f"scan.constant_velocity_window_s: {scan.error_records} gives no constant-velocity "
                                "window; set scan.constant_velocity_window_s = [start, end] (s)")
            elif not (rec.t_s[0] <= window[0] < window[1] <= rec.t_s[-1]):
                problems.append(f"scan.constant_velocity_window_s = {list(window)} must lie inside the records "
                                f"[{rec.t_s[0]:.6g}, {rec.t_s[-1]:.6g}] s of {scan.error_records}")
    if ctrl.preset == "coefficients":
        key = "controllers.frd" if ctrl.frd else "controllers.coefficients"
        spec = {"frd": ctrl.frd} if ctrl.frd else ctrl.coefficients
        attempt(key, lambda: controllers_from_spec(spec, list(plant.outputs), where=key))
    return problems


def cmd_check(args) -> int:
    from casapeak.config import load_config

    config = load_config(args.config)  # names are checked against the FMU's description there
    problems = _measured_data_problems(config)
    if problems:
        raise ex.MeasuredDataError(f"{args.config}: {len(problems)} problem(s) in the data files it names", problems)
    print(f"{args.config}: configuration is valid")
    return EXIT_OK


def cmd_design(args) -> int:
    from casapeak.config import load_config
    from casapeak.pipeline import run_study

    config = load_config(args.config)
    if args.out:
        config = config.with_values({"output.folder": args.out}, source=f"{args.config} with --out")
    if args.no_progress:
        config = config.with_values({"output.progress": False})
    try:
        result = run_study(config, overwrite=args.overwrite, report=not args.no_report)
    except ex.MeasuredDataError as err:  # the data files' problems, under the study that names them
        raise ex.MeasuredDataError(f"{args.config}: the data it names cannot be used: {err}") from err
    print(result.summary_text())
    # a filter that leaves the scanned axis worse (or no better) on the plant is not a success
    return EXIT_OK if result.succeeded else EXIT_DESIGN


def cmd_fleet(args) -> int:
    from casapeak.fleet import load_fleet, run_fleet

    result = run_fleet(load_fleet(args.config), args.out, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.no_progress, connect_timeout_s=args.connect_timeout_s)
    print(result.summary_text())
    return EXIT_OK if result.robust["status"] in ("designed", "skipped") else EXIT_DESIGN


def cmd_report(args) -> int:
    from casapeak.pipeline import write_report

    for path in write_report(args.run, fmt=args.format):
        print(f"wrote {path}")
    return EXIT_OK


def cmd_export(args) -> int:
    from casapeak.export import export_results

    result = export_results(args.run, args.out, sample_rate_hz=args.sample_rate_hz, formats=args.format,
                            precision=args.precision, what=args.what, structure=args.structure,
                            max_error_db=args.max_error_db, max_error_deg=args.max_error_deg,
                            verify=not args.no_verify)
    print(result.summary_text())
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``casapeak`` and its commands (info, frd, init, check, design, fleet,
    report, export), each command's function in its ``func`` default."""
    parser = argparse.ArgumentParser(
        prog="casapeak", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Peak-filter tuning for multi-axis precision stages from FRD of FMU plants.",
        epilog=EXAMPLES + "\n\n" + EXIT_CODES_HELP)
    from casapeak import __version__

    parser.add_argument("--version", action="version", version=f"casapeak {__version__}")
    parser.add_argument("--traceback", action="store_true", help="show the full traceback on errors")
    parser.add_argument("--show-fmu-output", action="store_true",
                        help="on an FMU worker's crash, time-out or bad reply, show a short escaped excerpt of "
                             "the end of what it printed (never kept in results)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name, func, help_text, example):
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           epilog=f"example:\n  {example}\n\n{EXIT_CODES_HELP}")
        p.set_defaults(func=func)
        return p

    p = add("info", cmd_info, "show an FMU's FMI version, kind, capabilities and variables",
            "casapeak info fmus/stage6dof.fmu")
    p.add_argument("fmu", help="path of the FMU")
    p.add_argument("--trusted", action="store_true", help="load in this process instead of a worker")
    p.add_argument("-v", "--verbose", action="store_true", help="also show the archive check's findings")
    p.add_argument("--timeout-s", type=float, default=60.0, help="time limit of each FMU call in the worker")
    p.add_argument("--memory-limit-mib", type=float, help="address-space limit of the worker (default 2048)")

    p = add("frd", cmd_frd, "linearise an FMU and write its frequency response (FRD, .npz)",
            "casapeak frd fmus/stage6dof.fmu --out stage_frd.npz --plot stage_bode.png")
    p.add_argument("fmu", help="path of the FMU")
    p.add_argument("--out", required=True, help="FRD file to write (.npz)")
    p.add_argument("--inputs", nargs="*", help="input names (default: the FMU's continuous real inputs; "
                   "none given: no inputs)")
    p.add_argument("--outputs", nargs="*", help="output or state names (default: the FMU's continuous real "
                   "outputs, or its states where it has none)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="set a parameter (repeatable)")
    p.add_argument("--state", action="append", metavar="NAME=VALUE", help="operating-point state (repeatable)")
    p.add_argument("--input", action="append", metavar="NAME=VALUE", help="operating-point input (repeatable)")
    p.add_argument("--method", default="auto", choices=["auto", "directional", "finite-difference"])
    p.add_argument("--n", type=int, default=1000, help="grid points (default 1000)")
    p.add_argument("--f-min-hz", type=float, default=1.0)
    p.add_argument("--f-max-hz", type=float, default=500.0)
    p.add_argument("--delay-s", type=float, default=None,
                   help="input delay e^(-s tau) added to the response, s (default 150 us, casapeak.loop.LOOP_DELAY_S: "
                        "the 10 kHz loop's one-sample computation delay plus the zero-order hold's half sample, the "
                        "delay the design study adds; 0 gives the FMU's own response)")
    p.add_argument("--plot", help="also write a Bode matrix plot (PNG)")
    p.add_argument("--trusted", action="store_true", help="load in this process instead of a worker")
    p.add_argument("--timeout-s", type=float, default=60.0, help="time limit of each FMU call in the worker")
    p.add_argument("--memory-limit-mib", type=float, help="address-space limit of the worker (default 2048)")

    p = add("init", cmd_init, "write a study configuration: the paper's defaults, or one that runs unchanged "
                               "for a given FMU", "casapeak init my_study.toml --fmu plant.fmu --scan y0")
    p.add_argument("path")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.add_argument("--fleet", action="store_true", help="write a fleet of the shipped stage (8 variants) instead")
    p.add_argument("--fmu", help="write the configuration for this FMU (names, FRD source, controllers 'auto')")
    p.add_argument("--pair", action="append", metavar="IN:OUT",
                   help="pair an FMU input with the output it controls (repeatable; default: declared order)")
    p.add_argument("--scan", metavar="OUT", help="the scanned output (default: the first pair's)")

    p = add("check", cmd_check, "validate a study configuration and list every problem",
            "casapeak check studies/paper.toml")
    p.add_argument("config")

    p = add("design", cmd_design, "run a design study: plant, scan, identification, both solvers, report",
            "casapeak design studies/paper.toml --out results/paper")
    p.add_argument("config", help="study configuration (TOML)")
    p.add_argument("--out", help="results folder (overrides output.folder)")
    p.add_argument("--overwrite", action="store_true", help="replace results of a different configuration")
    p.add_argument("--no-report", action="store_true", help="skip the report")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")

    p = add("fleet", cmd_fleet, "tune a fleet on Dask: every variant's study, one robust filter, held-out check",
            "casapeak fleet fleet.toml --out results/fleet --workers 2")
    p.add_argument("config", help="fleet configuration (TOML; 'casapeak init FILE --fleet' writes one)")
    p.add_argument("--out", required=True, help="fleet results folder (variants in OUT/variants/NAME)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="worker processes of a local Dask cluster (default: CPU count)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="use a running Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--connect-timeout-s", type=float, default=10.0, help="time limit to reach the scheduler")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")

    p = add("report", cmd_report, "make the comparison report of a results folder",
            "casapeak report results/paper --format both")
    p.add_argument("run", help="results folder written by 'casapeak design'")
    p.add_argument("--format", default="html", choices=["html", "markdown", "both"])

    p = add("export", cmd_export, "export the designed peak filters (or C_i F_i) as SOS, JSON, CSV, C99, FMU or .mat, "
                                  "each export verified", "casapeak export results/paper --out E --format sos,json,c,fmu")
    p.add_argument("run", help="results folder written by 'casapeak design'")
    p.add_argument("--out", required=True, help="folder to write the export into")
    p.add_argument("--sample-rate-hz", type=float, help="the controller's rate (default: the study's)")
    p.add_argument("--format", default="sos,json,c", help="comma-separated: sos, json, csv, c, fmu, mat "
                   "(default sos,json,c)")
    p.add_argument("--precision", default="double", choices=["double", "float", "q31"],
                   help="coefficients and arithmetic of the C code and the FMU (default double)")
    p.add_argument("--what", default="filter", choices=["filter", "loop"],
                   help="the peak filters alone, or the whole discrete controller C_i F_i")
    p.add_argument("--structure", default="auto", choices=["auto", "df2t", "delta"],
                   help="realisation: transposed direct form II, the delta operator, or the first that holds (auto)")
    p.add_argument("--max-error-db", type=float, default=0.1,
                   help="magnitude error the precision may add on the design grid, dB (default 0.1)")
    p.add_argument("--max-error-deg", type=float, default=1.0,
                   help="phase error the precision may add on the design grid, degrees (default 1)")
    p.add_argument("--no-verify", action="store_true", help="skip the re-check of (20)-(22) and the plant scan")
    return parser


#: The logger whose INFO lines are a command's progress (``[stage] done in 0.64 s``).
PROGRESS_LOGGER = "casapeak.pipeline"


class _StdoutProgress(logging.Handler):
    """Progress lines on the stdout of the moment (so pytest's capsys sees them), between tqdm's
    bars when a bar is shown (``tqdm.write`` moves them out of the way)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            from tqdm import tqdm

            tqdm.write(self.format(record), file=sys.stdout)
        except Exception:  # noqa: BLE001 - logging's own policy for a handler that fails
            self.handleError(record)


class _StderrWarnings(logging.StreamHandler):
    """casapeak's warnings and errors on the stderr of the moment."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):  # StreamHandler.__init__ assigns one; the property always uses sys.stderr
        pass


@contextlib.contextmanager
def _command_logging():
    """While a command runs: the pipeline's INFO lines on stdout, every casapeak WARNING and above on
    stderr, other INFO records (solver details) not shown. Restored afterwards, so that calling
    :func:`main` twice in one process does not print twice."""
    package = logging.getLogger("casapeak")
    progress = _StdoutProgress(logging.INFO)
    progress.addFilter(lambda r: r.name == PROGRESS_LOGGER and r.levelno < logging.WARNING)
    warnings = _StderrWarnings()
    warnings.setLevel(logging.WARNING)
    for h in (progress, warnings):
        h.setFormatter(logging.Formatter("%(message)s"))
        package.addHandler(h)
    level = package.level
    package.setLevel(logging.INFO)
    try:
        yield
    finally:
        package.setLevel(level)
        for h in (progress, warnings):
            package.removeHandler(h)


def main(argv: list[str] | None = None) -> int:
    """Run one ``casapeak`` command and turn every error into an exit code (table in the module
    docstring).

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments without the program name; ``None`` reads ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code: 0 success, 1 internal error, 2 usage or configuration, 3 FMU problem,
        4 design without a result, 5 results folder, 130 interrupted (Ctrl-C or SIGTERM). Errors are
        printed to stderr (with the traceback for internal errors or ``--traceback``).

    Raises
    ------
    SystemExit
        From argparse: code 0 after ``--help`` or ``--version``, code 2 for arguments it cannot
        parse.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    with _command_logging():
        return _run_command(args)


def _run_command(args) -> int:
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread: signals stay as they are
        pass
    from casapeak.fmu.worker import showing_fmu_output

    try:
        # read by every FMU worker session the command starts (casapeak.fmu.worker)
        with showing_fmu_output(bool(getattr(args, "show_fmu_output", False))):
            return args.func(args)
    except (Exception, KeyboardInterrupt) as err:  # noqa: BLE001 - every error becomes an exit code
        code = _error_code(err, getattr(args, "command", None))
        if args.traceback or code == EXIT_INTERNAL:
            import traceback

            traceback.print_exc()
        label = "interrupted" if code == EXIT_INTERRUPTED else f"error ({type(err).__name__})"
        message = (str(err) or "Ctrl-C") if code == EXIT_INTERRUPTED else (str(err) or repr(err))
        if isinstance(err, OSError) and not isinstance(err, ex.CasapeakError) and err.filename is not None:
            message = _path_error_text(err)
        if code == EXIT_INTERNAL:
            label = f"internal error ({type(err).__name__})"
            message += ("\nthis is a bug in casapeak, not in your input: please report it with the traceback above "
                        "(completed stages are kept in the results folder)")
        print(f"casapeak: {label}: " + textwrap.indent(printable(message), "  ").lstrip(), file=sys.stderr)
        excerpt = getattr(err, "fmu_output", None)
        if excerpt:
            print("  the FMU worker's last output (escaped):\n" + textwrap.indent(printable(excerpt), "    | "),
                  file=sys.stderr)
        return code
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
