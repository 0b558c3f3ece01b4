"""The command line's logging (progress on stdout, warnings on stderr, nothing left behind) and the
pipeline's background imports."""

import logging
import sys

from casapeak import pipeline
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


def test_background_import_fills_sys_modules_and_leaves_failures_to_the_stage(monkeypatch):
    sys.modules.pop("json.tool", None)
    thread = pipeline.import_in_background(("casapeak_no_such_module", "json.tool"))
    thread.join(10.0)
    assert not thread.is_alive() and "json.tool" in sys.modules  # the failure before it did not stop it
    monkeypatch.setenv(pipeline.NO_BACKGROUND_IMPORTS_VARIABLE, "1")
    assert pipeline.import_in_background(("json.tool",)) is None
    assert pipeline.import_in_background(()) is None
