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
import sys
import textwrap
from pathlib import Path

from casapeak import exceptions as ex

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
  casapeak frd fmus/stage6dof.fmu --out stage_frd.npz --plot stage_bode.png
  casapeak frd fmus/stage6dof.fmu --param mass_kg=30 --inputs F_x --outputs x --out x.npz
  casapeak init studies/my_study.toml
  casapeak init my.toml --fmu plant.fmu --pair u0:y0 --pair u1:y1 --scan y1
  casapeak design studies/paper.toml --out results/paper
  casapeak report results/paper --format both"""


def _error_code(err: BaseException) -> int:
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
    return EXIT_INTERNAL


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
def cmd_info(args) -> int:
    from casapeak.fmu import check_archive, load_fmu

    info = check_archive(args.fmu)
    model = load_fmu(args.fmu, isolated=not args.trusted, timeout_s=args.timeout_s)
    print(model.describe())
    if args.verbose:
        print(f"\narchive: {info}")
    return EXIT_OK


def cmd_frd(args) -> int:
    from casapeak.config import STAGE_AXES, STAGE_COMMANDS
    from casapeak.fmu import load_fmu
    from casapeak.frd import paper_grid_rad_s

    model = load_fmu(args.fmu, isolated=not args.trusted, timeout_s=args.timeout_s)
    inputs = args.inputs or list(STAGE_COMMANDS)
    outputs = args.outputs or list(STAGE_AXES)
    lin = model.linearise(inputs=inputs, outputs=outputs, parameters=_parse_assignments(args.param, "--param"),
                          states=_parse_assignments(args.state, "--state") or None, method=args.method)
    omega = paper_grid_rad_s(args.n, args.f_min_hz, args.f_max_hz)
    frd = lin.to_frd(omega, input_delay_s=args.delay_s)
    path = frd.save(args.out)
    print(f"wrote {path}: {frd}")
    if lin.crosscheck:
        print("directional derivatives against finite differences: largest relative difference "
              f"{lin.crosscheck['max_rel']:.3g}")
    if args.plot:
        from casapeak.report.plots import bode_matrix

        print(f"wrote {bode_matrix(args.plot, frd)}")
    return EXIT_OK


def cmd_init(args) -> int:
    from casapeak._atomic import atomic_write_text
    from casapeak.config import default_config, dumps

    path = Path(args.path)
    if path.exists() and not args.force:
        raise ex.ConfigError(f"{path} exists; use --force to replace it")
    if args.fmu is None:
        if args.pair or args.scan:
            raise ex.ConfigError("--pair and --scan need --fmu FMU")
        config = default_config()
        # the shipped stage by absolute path, results next to the file: it runs from any folder
        config["plant"]["fmu"] = str(Path(__file__).resolve().parents[1] / "fmus" / "stage6dof.fmu")
        config["output"]["folder"] = str(path.resolve().parent / "results" / path.stem)
        header = "# casapeak design study; defaults are the paper's x-axis case\n"
    else:
        from casapeak.fmu_config import config_for_fmu

        config = config_for_fmu(args.fmu, path, pairs=args.pair, scan=args.scan)
        header = (f"# casapeak design study for {Path(args.fmu).name}: inputs and outputs paired as below, "
                  f"scanned output {config['scan']['axis']!r}\n")
    atomic_write_text(path, header + dumps(config))
    print(f"wrote {path}")
    return EXIT_OK


def cmd_check(args) -> int:
    from casapeak.config import load_config
    from casapeak.fmu_config import check_names_against_fmu

    check_names_against_fmu(load_config(args.config))
    print(f"{args.config}: configuration is valid")
    return EXIT_OK


def cmd_design(args) -> int:
    from casapeak.config import load_config
    from casapeak.pipeline import run_study

    config = load_config(args.config)
    from casapeak.fmu_config import check_names_against_fmu

    check_names_against_fmu(config)
    if args.out:
        config["output"]["folder"] = args.out
    if args.no_progress:
        config["output"]["progress"] = False
    result = run_study(config, overwrite=args.overwrite, report=not args.no_report)
    print(result.summary_text())
    return EXIT_OK


def cmd_report(args) -> int:
    from casapeak.pipeline import write_report

    for path in write_report(args.run, fmt=args.format):
        print(f"wrote {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="casapeak", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Peak-filter tuning for multi-axis precision stages from FRD of FMU plants.",
        epilog=EXAMPLES + "\n\n" + EXIT_CODES_HELP)
    from casapeak import __version__

    parser.add_argument("--version", action="version", version=f"casapeak {__version__}")
    parser.add_argument("--traceback", action="store_true", help="show the full traceback on errors")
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
    p.add_argument("-v", "--verbose", action="store_true", help="also show the archive check")
    p.add_argument("--timeout-s", type=float, default=60.0, help="time limit of each FMU call in the worker")

    p = add("frd", cmd_frd, "linearise an FMU and write its frequency response (FRD, .npz)",
            "casapeak frd fmus/stage6dof.fmu --out stage_frd.npz --plot stage_bode.png")
    p.add_argument("fmu", help="path of the FMU")
    p.add_argument("--out", required=True, help="FRD file to write (.npz)")
    p.add_argument("--inputs", nargs="+", help="input names (default: the stage's 6 commands)")
    p.add_argument("--outputs", nargs="+", help="output names (default: the stage's 6 positions)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="set a parameter (repeatable)")
    p.add_argument("--state", action="append", metavar="NAME=VALUE", help="operating-point state (repeatable)")
    p.add_argument("--method", default="auto", choices=["auto", "directional", "finite-difference"])
    p.add_argument("--n", type=int, default=1000, help="grid points (default 1000)")
    p.add_argument("--f-min-hz", type=float, default=1.0)
    p.add_argument("--f-max-hz", type=float, default=500.0)
    p.add_argument("--delay-s", type=float, default=0.0, help="input delay added to the response")
    p.add_argument("--plot", help="also write a Bode matrix plot (PNG)")
    p.add_argument("--trusted", action="store_true", help="load in this process instead of a worker")
    p.add_argument("--timeout-s", type=float, default=60.0, help="time limit of each FMU call in the worker")

    p = add("init", cmd_init, "write a study configuration: the paper's defaults, or one that runs unchanged "
                               "for a given FMU", "casapeak init my_study.toml --fmu plant.fmu --scan y0")
    p.add_argument("path")
    p.add_argument("--force", action="store_true", help="replace an existing file")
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

    p = add("report", cmd_report, "make the comparison report of a results folder",
            "casapeak report results/paper --format both")
    p.add_argument("run", help="results folder written by 'casapeak design'")
    p.add_argument("--format", default="html", choices=["html", "markdown", "both"])
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (Exception, KeyboardInterrupt) as err:  # noqa: BLE001 - every error becomes an exit code
        code = _error_code(err)
        if args.traceback or code == EXIT_INTERNAL:
            import traceback

            traceback.print_exc()
        label = "interrupted" if code == EXIT_INTERRUPTED else f"error ({type(err).__name__})"
        message = str(err) or repr(err)
        print(f"casapeak: {label}: " + textwrap.indent(message, "  ").lstrip(), file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
