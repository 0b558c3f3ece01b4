"""The study runner: the stage table (:data:`STAGE_FUNCTIONS`) and the one loop that runs the stages
of one or several studies (:func:`run_studies`) with resume, manifest, lock and progress.

:func:`run_study` (one plant), :func:`run_robust_study` (``[robust] plants``: every plant's study
stage by stage, the design on all of them at once) and a fleet's per-variant task
(:func:`casapeak.fleet.tasks.run_variant`) all run through :func:`run_studies`. The runner knows the
stage modules (:mod:`casapeak.study.plant` ... :mod:`casapeak.study.verdict`,
:mod:`casapeak.study.robust`); none of them imports it.
"""

from __future__ import annotations

import functools
import importlib
import logging
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from casapeak.exceptions import SpecificationError
from casapeak.plant_recipe import PlantRecipe
from casapeak.results import RunFolder, read_manifest
from casapeak.study.controllers import stage_controllers
from casapeak.study.design import stage_design
from casapeak.study.evaluation import stage_evaluation
from casapeak.study.identification import stage_identification
from casapeak.study.plant import stage_plant
from casapeak.study.robust import (ROBUSTNESS_FILE, RobustStudyResult, check_copies, check_robust_call,
                                   robustness_table, stage_robust_design, stage_robust_filter, variant_config)
from casapeak.study.scan import stage_scan
from casapeak.study.spectrum import stage_spectrum
from casapeak.study.study import PROGRESS_LOGGER, STAGES, Study
from casapeak.study.verdict import stage_verdict
from casapeak.study.verification import stage_verification

__all__ = ["STAGES", "STAGE_FUNCTIONS", "StudyResult", "run_studies", "run_study", "run_robust_study", "write_report",
           "import_in_background", "draw_plant_figure_in_background"]

logger = logging.getLogger(PROGRESS_LOGGER)

#: Stage name -> its function ``(study) -> (summary, arrays)``, in :data:`STAGES` order.
STAGE_FUNCTIONS = {"plant": stage_plant, "controllers": stage_controllers, "scan": stage_scan,
                   "identification": stage_identification, "spectrum": stage_spectrum, "design": stage_design,
                   "evaluation": stage_evaluation, "verification": stage_verification, "verdict": stage_verdict}


#: Third-party modules the later stages need, imported in a background thread while the plant
#: stage and the FMU stages run: then the main process only waits for the FMU worker, and these
#: imports cost 1-1.5 s of the main job (``python -X importtime -m casapeak.cli design
#: studies/paper.toml`` at load 2: scipy.signal 0.66 s, cvxpy 0.23 s, matplotlib's figure and Agg
#: 0.37 s). Only modules that never import casapeak, so that the thread and the stages cannot wait
#: on each other's import locks.
SIGNAL_MODULES = ("scipy.signal",)                   # controllers, scan, spectrum, evaluation
DESIGN_MODULES = ("casadi", "cvxpy", "clarabel", "scipy.optimize")
REPORT_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.collections",
                  "matplotlib.patches")


def _later_stage_modules(stages, report: bool) -> tuple[str, ...]:
    """The modules of :data:`SIGNAL_MODULES`, :data:`DESIGN_MODULES` and :data:`REPORT_MODULES` that
    the stages to run (and the report) will import."""
    return (SIGNAL_MODULES * any(s != "plant" for s in stages) + DESIGN_MODULES * ("design" in stages)
            + REPORT_MODULES * bool(report))


@dataclass
class StudyResult:
    """What :func:`run_study` returns.

    Attributes
    ----------
    folder : Path
        The results folder.
    summaries : dict
        Stage name -> the stage's JSON summary, for the stages run or kept.
    reports : list of Path
        The report files written (none with ``report=False``).
    """

    folder: Path
    summaries: dict[str, dict]
    reports: list[Path]

    def summary_text(self) -> str:
        lines = [f"results: {self.folder} ({read_manifest(self.folder)['status']})"]
        verdict = self.summaries.get("verdict") or {}
        if "status" in verdict:
            from casapeak.verdict import verdict_line

            lines.insert(0, verdict_line(verdict))
        design = self.summaries.get("design", {})
        for axis, d in design.get("axes", {}).items():
            for solver in ("nlp", "cccp"):
                s = d.get(solver)
                if s:
                    filters = "; ".join(f"f0={p['freq_hz']:.4g} Hz rho={p['rho']:.4g} eta={p['eta']:.3g}"
                                        for p in s["params"])
                    lines.append(f"  {axis} {s['solver']:6s} alpha={s['alpha']:.6g} {filters} status={s['status']}")
            ag = d["agreement"]
            lines.append(f"  {axis} agreement: {ag['verdict']}: {ag['explanation']}")   # design.json's words
            w = d.get("window") or {}
            if w.get("judged"):
                lines.append(f"  {axis} scan window: predicted peak-to-peak x {w['ratio']:.4g} with the filter "
                             f"({'the window condition binds' if w['binds'] else 'the window condition is slack'})")
        ev = self.summaries.get("evaluation")
        if ev:
            lines.append(ev["text"])
        lines += [f"report: {p}" for p in self.reports]
        if "status" in verdict:
            lines.append(verdict_line(verdict))   # first and last: the line a reader sees
        return "\n".join(lines)

    @property
    def succeeded(self) -> bool:
        """The verdict is ``improved`` (a study without a verdict stage has not succeeded)."""
        from casapeak.verdict import SUCCESS

        return (self.summaries.get("verdict") or {}).get("status") == SUCCESS


def _in_background(name: str, tasks) -> threading.Thread | None:
    """Run ``tasks`` (``(label, callable)`` pairs) one after the other in a daemon thread and return
    it; None when there is nothing to do. A task
    that fails is only logged: the stage that needs its result does the work itself and raises what
    is wrong."""
    tasks = list(tasks)
    if not tasks:
        return None

    def work():
        for label, task in tasks:
            try:
                task()
            except Exception as err:  # noqa: BLE001 - reported by the stage that needs it
                logger.debug("background %s failed (%s: %s); the stage that needs it does it", label,
                             type(err).__name__, err)

    thread = threading.Thread(target=work, name=name, daemon=True)
    thread.start()
    return thread


def import_in_background(modules) -> threading.Thread | None:
    """Import ``modules`` in a daemon thread; return it (None when there are none).

    The thread only fills ``sys.modules`` earlier: a module that fails to import here is left for
    the stage that needs it, which then raises the error itself.

    Parameters
    ----------
    modules : sequence of str
        Module names, imported in this order.
    """
    return _in_background("casapeak-imports", ((f"import of {name}", functools.partial(importlib.import_module, name))
                                               for name in modules))


def draw_plant_figure_in_background(folder: Path) -> threading.Thread | None:
    """Draw the report's plant figure (:func:`casapeak.report.study_figures.draw_plant_figure`) in a
    daemon thread, while the FMU worker runs the scan and the identification and this process only
    waits; return the thread.

    The report module is imported here, in the calling thread, so that the thread imports nothing of
    casapeak while a stage may (no two threads waiting on each other's import locks). A failure is
    only logged: the report draws the figure itself then, and raises what is wrong.

    Parameters
    ----------
    folder : Path
        The results folder, its plant stage complete.
    """
    from casapeak.report.study_figures import draw_plant_figure

    return _in_background("casapeak-plant-figure",
                          [("drawing of the plant figure", functools.partial(draw_plant_figure, folder))])


def run_studies(studies: Mapping[str, Study], stages: Sequence[str] = STAGES, report: str | None = None,
                after_stage: Callable[[str], None] | None = None,
                before_report: Callable[[dict], None] | None = None,
                record_verdict: bool = True) -> tuple[dict[str, dict], list[Path]]:
    """Run (or resume) ``stages`` of every study, stage by stage over the studies, then the report.

    A stage complete in a study's folder is kept (:meth:`Study.stage`); the folders' manifests
    record each stage as it completes, and the run as complete (with its verdict) once every
    stage and the report are done, or as failed with the error that stopped it. Each study's
    FMU worker and the background threads end before the report is drawn.

    Parameters
    ----------
    studies : mapping of str to Study
        The studies by name, each with its own open (locked) results folder; the first one's
        folder gets the report. Their folders are closed at the end.
    stages : sequence of str
        The stages to run, in :data:`STAGES` order (a run is complete only with all of them).
    report : {"html", "markdown", "both"} or None
        The report's format (:func:`write_report` of the first study's folder); None: no report.
    after_stage : callable(str), optional
        Called with each stage's name once every study has it (e.g. a check across the studies).
    before_report : callable(dict), optional
        Called with the summaries (name -> stage -> summary) after the stages, before the report.
    record_verdict : bool
        Write each complete study's verdict into its manifest (a robust study's plants: not).

    Returns
    -------
    (dict, list of Path)
        Study name -> stage name -> that stage's summary; the report files written.
    """
    from tqdm import tqdm

    studies = dict(studies)
    first = next(iter(studies.values()))
    # One bar over the stages (shown on a terminal only); the scan's and the identification's own
    # bars are shown too when the FMU runs in this process (a worker's output goes to its log).
    bar = tqdm(total=len(stages) * len(studies), desc="casapeak study", unit="stage", disable=not first.progress,
               leave=False)
    imports = import_in_background(_later_stage_modules(stages, bool(report)))
    plant_figure = None
    summaries: dict[str, dict] = {name: {} for name in studies}
    try:
        for stage in stages:
            for name, study in studies.items():
                bar.set_postfix_str(stage)
                if (stage == "scan" and report and study is first and study.run.has_stage("plant")
                        and not study.run.has_stage("scan")):
                    plant_figure = draw_plant_figure_in_background(study.run.path)
                summaries[name][stage] = study.stage(stage, lambda s=study, n=stage: s.stage_function(n)(s))
                bar.update()
            if after_stage is not None:
                after_stage(stage)
        # Neither the FMU workers nor the background threads are needed by the report; ended first, so
        # that the report draws in a process with no other thread (it may fork to draw in parallel).
        for study in studies.values():
            study.close()
        for thread in (imports, plant_figure):
            if thread is not None:
                thread.join()
        if before_report is not None:
            before_report(summaries)
        reports = []
        if report:
            first.log("[report] ...")
            t0 = time.perf_counter()
            reports = write_report(first.run.path, fmt=report)
            first.log(f"[report] done in {time.perf_counter() - t0:.2f} s: " + ", ".join(str(p) for p in reports))
        if tuple(stages) == STAGES:
            for name, study in studies.items():
                if record_verdict:
                    # the run is complete; whether it succeeded is the verdict's (scripts read both here)
                    study.run.manifest["verdict"] = summaries[name]["verdict"].get("status")
                study.run.mark_complete()  # only once the report exists (it reads "every stage done" as complete)
    except BaseException as err:
        for study in studies.values():
            study.run.mark_failed(err)
        raise
    finally:
        bar.close()
        for study in studies.values():
            study.close()
            study.run.close()
        for thread in (imports, plant_figure):
            if thread is not None:
                thread.join(timeout=30.0)  # not left working in an interpreter that shuts down
    return summaries, reports


def run_study(config: dict, overwrite: bool = False, report: bool = True, stages=STAGES,
              log: Callable[[str], None] | None = None, recipe: PlantRecipe | None = None,
              overrides: dict[str, Callable] | None = None) -> StudyResult:
    """Run (or resume) a design study described by a validated configuration.

    Parameters
    ----------
    config : dict
        A configuration as :func:`casapeak.config.load_config` returns it; ``output.folder`` is
        the results folder.
    overwrite : bool
        Start again in a folder that holds another study's results (else ResultsFolderError).
    report : bool
        Write the report (``output.report``: html, markdown or both) after the stages.
    stages : sequence of str
        The stages to run, in :data:`STAGES` order (the run is complete only with all of them).
    log : callable(str), optional
        Receives each progress line (``[stage] ...``, ``[stage] done in 0.64 s``); default: the
        ``casapeak.pipeline`` logger at INFO (the command line shows these on stdout).
    recipe, overrides
        The extension points of :class:`Study`.

    A config with ``robust.plants`` is a robust study (:func:`run_robust_study`).
    """
    log = logger.info if log is None else log
    from casapeak.config import as_study_config

    config = as_study_config(config)  # a dict is validated here
    if config.robust.plants:
        check_robust_call(recipe, overrides)
        if tuple(stages) != STAGES:
            raise SpecificationError("robust.plants: a robust study runs every stage")
        return run_robust_study(config, overwrite=overwrite, report=report, log=log)

    run = RunFolder(config.output.folder, config, overwrite=overwrite, lock=True)
    try:
        study = Study(config, run, progress=_progress(config), log=log, recipe=recipe,
                      overrides=dict(overrides or {}), stage_functions=STAGE_FUNCTIONS)
    except BaseException as err:
        run.mark_failed(err)
        run.close()
        raise
    summaries, reports = run_studies({"study": study}, stages, report=config.output.report if report else None)
    return StudyResult(run.path, summaries["study"], reports)


def run_robust_study(config: dict, overwrite: bool = False, report: bool = True,
                     log: Callable[[str], None] | None = None) -> RobustStudyResult:
    """Run (or resume) a study with ``robust.plants``: see :mod:`casapeak.study.robust`.

    Parameters
    ----------
    config : dict
        A validated study configuration with ``robust.plants``.
    overwrite : bool, optional
        Replace results folders written for a different configuration.
    report : bool, optional
        Write the report (format ``output.report``) at the end.
    log : callable, optional
        Called with each progress line (a further plant's lines prefixed with its name); default:
        the ``casapeak.pipeline`` logger at INFO.

    Returns
    -------
    RobustStudyResult

    Raises
    ------
    InfeasibleError
        When no filter satisfies (20)-(22) on every plant (naming the plants that hold it back).
    ResultsError
        When a results folder cannot be used, or a resumed plant's study holds other filters
        than the robust design's.
    """
    from casapeak.atomic import atomic_write_text
    from casapeak.atomic import atomic_write_text
    from casapeak.config import robust_plant_configs
    from casapeak.results import dumps_json

    log = logger.info if log is None else log
    from casapeak.config import as_study_config

    config = as_study_config(config)  # a dict is validated here
    base_name = config.robust.base_name
    progress = _progress(config)
    studies: dict = {}
    runs = [RunFolder(config.output.folder, config, overwrite=overwrite, lock=True)]
    try:
        main = Study(config, runs[0], progress=progress, log=log, stage_functions=STAGE_FUNCTIONS,
                     overrides={"design": lambda s: stage_robust_design(s, studies)})
        studies[base_name] = main
        for plant in robust_plant_configs(config):
            vc = variant_config(config, plant)
            runs.append(RunFolder(vc.output.folder, vc, overwrite=overwrite, lock=True))
            studies[plant["name"]] = Study(vc, runs[-1], progress=progress,
                                           log=lambda text, n=plant["name"]: log(f"({n}) {text}"),
                                           stage_functions=STAGE_FUNCTIONS,
                                           overrides={"design": lambda s: stage_robust_filter(s, main)})
    except BaseException as err:
        for r in runs:
            r.mark_failed(err)
            r.close()
        raise
    robustness: dict = {}

    def after_stage(stage: str) -> None:
        if stage == "design":       # a resumed plant's kept design must be the robust one
            check_copies(main, studies)

    def write_robustness(summaries: dict) -> None:
        robustness.update(robustness_table(studies, summaries))
        atomic_write_text(runs[0].path / ROBUSTNESS_FILE, dumps_json(robustness))

    # stage by stage over the plants: the design needs every spectrum
    summaries, reports = run_studies(studies, STAGES, report=config.output.report if report else None,
                                     after_stage=after_stage, before_report=write_robustness, record_verdict=False)
    return RobustStudyResult(runs[0].path, summaries, robustness, reports)


def _progress(config: dict) -> bool:
    """Progress bars for this run: ``output.progress`` and a terminal to draw them on."""
    return bool(config.output.progress) and sys.stderr.isatty()


def write_report(folder, fmt: str = "html") -> list[Path]:
    """Figures and the comparison report of a results folder; return the written report files.

    Parameters
    ----------
    folder : str or Path
        A results folder with every stage the report needs (ResultsError otherwise).
    fmt : {"html", "markdown", "both"}
        Which report files to write.
    """
    from casapeak.report.study_report import study_report

    return study_report(Path(folder), fmt=fmt)
