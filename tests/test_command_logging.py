"""The command line's logging (progress on stdout, warnings on stderr, nothing left behind) and the
runner's background imports."""

import logging
import sys

from casapeak.study import runner
from casapeak.cli import _command_logging


def test_progress_lines_on_stdout_warnings_on_stderr_and_solver_details_hidden(capsys):
    with _command_logging():
        logging.getLogger("casapeak.pipeline").info("[plant] done in 0.19 s")
        logging.getLogger("casapeak.design.global_check").info("exact maximum after 400 evaluations")
        logging.getLogger("casapeak.design.global_check").warning("the search hit its bound")
    logging.getLogger("casapeak.pipeline").info("after the command: not shown")
    out, err = capsys.readouterr()
    assert out == "[plant] done in 0.19 s\n"
    assert err == "the search hit its bound\n"


def test_handlers_are_removed_after_the_command():
    package = logging.getLogger("casapeak")
    before = (list(package.handlers), package.level)
    with _command_logging():
        assert len(package.handlers) == len(before[0]) + 2
    assert (list(package.handlers), package.level) == before


def test_background_import_fills_sys_modules_and_leaves_failures_to_the_stage():
    sys.modules.pop("json.tool", None)
    thread = runner.import_in_background(("casapeak_no_such_module", "json.tool"))
    thread.join(10.0)
    assert not thread.is_alive() and "json.tool" in sys.modules  # the failure before it did not stop it
    assert runner.import_in_background(()) is None


def test_the_plant_figure_drawn_ahead_is_the_one_the_report_keeps(small_study, tmp_path, caplog):
    # draw_plant_figure (run by the study while the FMU worker scans) must give the key the report's
    # draw_figures computes for the same figure, so that the report keeps it instead of redrawing it
    import logging
    import shutil

    from casapeak.report.study_figures import draw_plant_figure
    from casapeak.report.study_report import study_report

    folder = tmp_path / "run"
    shutil.copytree(small_study, folder, ignore=shutil.ignore_patterns("figures", "report.*"))
    (drawn,) = draw_plant_figure(folder)
    assert drawn.redrawn and drawn.path == folder / "figures" / "plant_bode.png"
    stamp = drawn.path.stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="casapeak.report.study_figures"):
        study_report(folder)
    assert drawn.path.stat().st_mtime_ns == stamp  # kept, not drawn again
    assert any("1 kept" in r.getMessage() for r in caplog.records)

