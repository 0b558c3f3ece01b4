"""How the report's figures are drawn and kept: plain-text log decades without minor ticks, nothing
overlapping, a failed figure named, and the figure cache keyed on the stage files and the versions
of casapeak and matplotlib.

References: the decades of a log axis are the powers of ten in view (the definition of a log
scale's major ticks); a figure is redrawn exactly when what it is drawn from changed.
"""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.legend import Legend

import casapeak
from casapeak.exceptions import DataError
from casapeak.report import plots
from casapeak.report.numbers import decade_labels
from casapeak.report.run_files import read_run
from casapeak.report.study_figures import FigureSpec, axis_loops, draw_figures, figure_specs

F_HZ = np.logspace(0, np.log10(500.0), 400)  # 1 to 500 Hz, as the paper's grid
S = 1 / (1 + (2 * np.pi * 40) ** 2 / (2j * np.pi * F_HZ) ** 2)  # a double integrator's sensitivity


@pytest.fixture(scope="module")
def small_run(small_study):
    run = read_run(small_study)
    return run, figure_specs(run, axis_loops(run))


@pytest.mark.parametrize("values, labels", [
    ([0.1, 1.0, 10.0, 100.0, 1000.0], ["0.1", "1", "10", "100", "1000"]),
    ([1e-20, 1e-19, 1e-18], ["10⁻²⁰", "10⁻¹⁹", "10⁻¹⁸"]),
    ([1.0, 10.0, 1e4], ["10⁰", "10¹", "10⁴"]),         # one decade beyond 1000: all as powers
    ([-100.0, 0.0, 100.0], ["-100", "0", "100"]),      # a symlog axis
    ([3.0, 30.0], ["3", "30"]),                        # not a decade: written as a number
])
def test_decade_labels_known_answers(values, labels):
    assert decade_labels(values) == labels


def test_a_log_axis_of_several_decades_has_plain_decades_and_no_minor_ticks():
    fig = plots.draw_sensitivity_vs_weight(F_HZ, None, S, np.full(F_HZ.size, 0.5)).figure
    FigureCanvasAgg(fig).draw()
    axis = fig.axes[0].xaxis
    assert axis.get_minorticklocs().size == 0
    shown = [t.get_text() for t in _drawn_labels(axis)]
    assert shown == ["1", "10", "100"]  # plain text, no mathtext


def test_labels_titles_and_legends_do_not_overlap_or_leave_the_figure(small_run):
    _, specs = small_run
    checked = 0
    for spec in specs:
        fig = spec.draw().figure
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        texts = [fig._suptitle] if fig._suptitle is not None else []
        for ax in fig.axes:
            texts += [ax.title, ax.xaxis.label, ax.yaxis.label, *_drawn_labels(ax.xaxis), *_drawn_labels(ax.yaxis)]
        boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in texts if t.get_visible() and t.get_text()]
        boxes += [("legend", leg.get_window_extent(renderer)) for leg in fig.findobj(Legend)]
        W, H = fig.bbox.width, fig.bbox.height
        for label, b in boxes:
            assert b.x0 >= -0.5 and b.y0 >= -0.5 and b.x1 <= W + 0.5 and b.y1 <= H + 0.5, (spec.name, label)
        for i, (la, a) in enumerate(boxes):
            for lb, b in boxes[i + 1:]:
                assert not _overlap(a, b), f"{spec.name}: {la!r} overlaps {lb!r}"
                checked += 1
    assert checked > 1000


def _drawn_labels(axis):
    """The tick labels matplotlib draws: those of the ticks in view (the axis keeps others)."""
    lo, hi = sorted(axis.get_view_interval())
    slack = 1e-9 * (hi - lo)
    return [t for x, t in zip(axis.get_majorticklocs(), axis.get_ticklabels()) if lo - slack <= x <= hi + slack]


def _overlap(a, b, px=0.5) -> bool:
    return min(a.x1, b.x1) - max(a.x0, b.x0) > px and min(a.y1, b.y1) - max(a.y0, b.y0) > px


def _failing():
    raise DataError("F has 0 finite points; expected the filter's response on the grid")


def _cheap(specs):
    return [s for s in specs if s.name.startswith(("sensitivity", "error_time"))]


def test_a_failed_figure_is_named_and_the_others_are_kept(small_run, tmp_path):
    run, specs = small_run
    good = _cheap(specs)
    bad = FigureSpec("broken_x", "a figure that cannot be drawn", ("design",), _failing)
    with pytest.raises(DataError, match=r"1 figure could not be drawn: figure broken_x: F has 0 finite points"):
        draw_figures(run, [good[0], bad, good[1]], tmp_path)
    index = json.loads((tmp_path / "index.json").read_text())
    assert sorted(index) == sorted(s.name for s in good)  # what was drawn is recorded
    assert all((tmp_path / f"{s.name}.png").is_file() for s in good) and not (tmp_path / "broken_x.png").exists()


def test_figures_are_redrawn_exactly_when_their_stage_files_or_the_versions_change(small_run, tmp_path, monkeypatch):
    run, specs = small_run
    cheap = _cheap(specs)  # sensitivity from the design stage; the error in time from scan and evaluation
    assert [s.stages for s in cheap] == [("design",), ("scan", "evaluation")]

    def redrawn():
        return [f.path.stem for f in draw_figures(run, cheap, tmp_path) if f.redrawn]

    assert redrawn() == [s.name for s in cheap]
    assert redrawn() == []  # nothing changed: both kept
    # the design stage re-run with another result: its files' sha256 in the manifest change
    files = run.manifest["stages"]["design"]["files"]
    monkeypatch.setitem(files, "design.json", "0" * 64)
    assert redrawn() == [cheap[0].name]
    monkeypatch.setattr(casapeak, "__version__", casapeak.__version__ + ".post1")
    assert redrawn() == [s.name for s in cheap]
    monkeypatch.setattr(matplotlib, "__version__", matplotlib.__version__ + ".post1")
    assert redrawn() == [s.name for s in cheap]
    assert redrawn() == []
    (tmp_path / f"{cheap[1].name}.png").unlink()  # a PNG gone is drawn again
    assert redrawn() == [cheap[1].name]
