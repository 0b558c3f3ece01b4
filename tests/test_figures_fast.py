"""The report's fast drawing path: ticks drawn as a few artists, the measured layout, RGB PNGs, and
the figures drawn in forked children; each against what matplotlib itself (or the serial path) gives.

References: the minor ticks of a log axis are ``k 10^n`` for ``k = 2..9`` (the definition of a
log scale's subdivisions, and what matplotlib's ``LogLocator(subs='auto')`` returns on an axis of
a few decades); the major ticks of an axis are what matplotlib's default locator for its scale
returns for that axis at its final size; a PNG's pixels are those matplotlib's own PNG writer
produces for the same figure.
"""

from __future__ import annotations

import io
import json
import os
import shutil

import matplotlib
import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.legend import Legend
from matplotlib.text import Text
from matplotlib.ticker import AutoLocator, LogLocator

from casapeak.exceptions import DataError
from casapeak.report import figure_pool, plots
from casapeak.report.figure_layout import classic_drawing
from casapeak.report.flat_ticks import DecadeFormatter, decade_text, plain_label
from casapeak.report.png import figure_png
from casapeak.report.run_files import read_run
from casapeak.report.study_figures import FigureSpec, axis_loops, draw_figures, figure_specs

F_HZ = np.logspace(0, np.log10(500.0), 400)  # 1 to 500 Hz, as the paper's grid
S = 1 / (1 + (2 * np.pi * 40) ** 2 / (2j * np.pi * F_HZ) ** 2)  # a double integrator's sensitivity


def _collection(ax, gid):
    found = [c for c in ax.collections if c.get_gid() == gid]
    assert len(found) <= 1, gid
    return found[0] if found else None


def _mark_positions(ax, name, kind):
    c = _collection(ax, f"{kind}_{name}")
    if c is None:
        return np.zeros(0)
    offsets = np.asarray(c.get_offsets())
    return np.sort(offsets[:, 0] if name == "x" else offsets[:, 1])


def _sensitivity_figure():
    return plots.draw_sensitivity_vs_weight(F_HZ, None, S, np.full(F_HZ.size, 0.5))


# --- decade labels --------------------------------------------------------------------------------
@pytest.mark.parametrize("exponent, plain, text", [
    (0, True, "1"), (2, True, "100"), (3, True, "1000"), (-2, True, "0.01"),
    (-20, False, "10⁻²⁰"), (5, False, "10⁵"), (12, False, "10¹²"), (0, False, "10⁰"),
])
def test_decade_text_known_answers(exponent, plain, text):
    assert decade_text(exponent, plain) == text


def test_decade_formatter_writes_one_axis_alike():
    fig = _sensitivity_figure().figure
    axis = fig.axes[0].xaxis  # 1 to 500 Hz: decimals
    f = DecadeFormatter()
    f.set_axis(axis)
    assert f.format_ticks([1.0, 10.0, 100.0]) == ["1", "10", "100"]
    axis.axes.set_xlim(1e-6, 1e2)  # a decade below 0.01 in view: every decade as a power of ten
    assert f.format_ticks([1e-6, 1e-3, 1.0, 1e2]) == ["10⁻⁶", "10⁻³", "10⁰", "10²"]
    assert f(0.0) == "0" and f(-100.0) == "\N{MINUS SIGN}10²" and f(3.0) == "3"


def test_plain_label_unwraps_only_mathdefault_numbers():
    assert plain_label("$\\mathdefault{\N{MINUS SIGN}200}$") == "\N{MINUS SIGN}200"
    assert plain_label("$\\mathdefault{0.5}$") == "0.5"
    assert plain_label("$\\mathdefault{10^{2}}$") == "$\\mathdefault{10^{2}}$"  # a power stays mathtext
    assert plain_label("$x$") == "$x$"


# --- the ticks --------------------------------------------------------------------------------------
def test_minor_ticks_sit_where_log_axis_minor_ticks_belong():
    ax = _sensitivity_figure().figure.axes[0]
    expected = sorted(k * 10.0 ** n for n in range(3) for k in range(2, 10) if k * 10.0 ** n <= 500.0)
    assert np.allclose(_mark_positions(ax, "x", "minor_ticks"), expected, rtol=1e-12)
    assert np.allclose(_mark_positions(ax, "x", "major_ticks"), [1.0, 10.0, 100.0], rtol=1e-12)
    # the marks are matplotlib's minor ticks: rc length (points) and width, drawn outwards
    marks = _collection(ax, "minor_ticks_x")
    with matplotlib.rc_context(plots._rc()):
        size, width = matplotlib.rcParams["xtick.minor.size"], matplotlib.rcParams["xtick.minor.width"]
    assert np.allclose(marks.get_sizes(), size ** 2) and np.allclose(marks.get_linewidths(), width)
    assert np.allclose(marks.get_paths()[0].vertices[:, 1], [0.0, -1.0])  # from the spine downwards
    # no matplotlib Tick is left to draw them again
    assert len(ax.xaxis.get_majorticklocs()) == 0 and len(ax.xaxis.get_minorticklocs()) == 0


def test_major_ticks_grid_and_labels_are_what_matplotlib_would_draw(small_study):
    run = read_run(small_study)
    specs = figure_specs(run, axis_loops(run))
    checked = 0
    for spec in specs:
        fig = spec.draw().figure
        for ax in fig.axes:
            for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
                scale = axis.get_scale()
                if scale not in ("linear", "log") or _collection(ax, f"major_ticks_{name}") is None:
                    continue
                ref = LogLocator() if scale == "log" else AutoLocator()
                ref.set_axis(axis)
                lo, hi = sorted(axis.get_view_interval())
                with matplotlib.rc_context(plots._rc()):  # the tick label size sets how many ticks fit
                    want = np.asarray(ref.tick_values(lo, hi))
                want = want[(want >= lo - 1e-9 * abs(hi - lo)) & (want <= hi + 1e-9 * abs(hi - lo))]
                if scale == "log":
                    want = want[(want >= lo * (1 - 1e-12)) & (want <= hi * (1 + 1e-12))]
                got = _mark_positions(ax, name, "major_ticks")
                if spec.name.startswith("filter_bode") and name == "y" and ax.get_ylabel().startswith("phase"):
                    want = np.array([-180.0, -90.0, 0.0, 90.0, 180.0])  # set explicitly by the figure
                assert got.shape == want.shape and np.allclose(got, want, rtol=1e-9, atol=1e-12 * max(abs(lo), abs(hi))), \
                    (spec.name, ax.get_title(), name, got, want)
                grid = _collection(ax, f"grid_{name}")
                assert isinstance(grid, LineCollection) and len(grid.get_segments()) == got.size
                checked += 1
    assert checked > 40  # every cell of the Bode matrix and every panel was compared


def test_tick_labels_axis_labels_titles_and_legends_do_not_overlap(small_study):
    run = read_run(small_study)
    for spec in figure_specs(run, axis_loops(run)):
        fig = spec.draw().figure
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        legends = fig.findobj(Legend)
        in_legend = {id(t) for leg in legends for t in leg.findobj(Text)}
        # notes written inside an axes ("zero", "no values") are not furniture around it
        notes = {id(t) for ax in fig.axes for t in ax.texts if not (t.get_gid() or "").startswith(("tick_", "offset_"))}
        texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()
                 and id(t) not in in_legend and id(t) not in notes]
        boxes = [(t.get_text(), t.get_window_extent(renderer), t.axes) for t in texts]
        boxes += [("legend", leg.get_window_extent(renderer), None) for leg in legends]
        W, H = fig.bbox.width, fig.bbox.height
        for label, b, _ in boxes:
            assert b.x0 >= -0.5 and b.y0 >= -0.5 and b.x1 <= W + 0.5 and b.y1 <= H + 0.5, (spec.name, label)
        for i, (la, a, _) in enumerate(boxes):
            for lb, b, _ in boxes[i + 1:]:
                assert not _overlap(a, b), f"{spec.name}: {la!r} overlaps {lb!r}"
        # nor does any of them reach into another panel (a tick label into the panel above, ...)
        for label, b, owner in boxes:
            for ax in fig.axes:
                if ax is not owner:
                    assert not _overlap(b, ax.get_window_extent(renderer)), f"{spec.name}: {label!r} is in a panel"


def _overlap(a, b, px=0.5) -> bool:
    return min(a.x1, b.x1) - max(a.x0, b.x0) > px and min(a.y1, b.y1) - max(a.y0, b.y0) > px


def test_classic_drawing_keeps_matplotlibs_own_ticks_and_constrained_layout():
    with classic_drawing():
        fig = _sensitivity_figure().figure
    assert fig.get_layout_engine() is not None
    ax = fig.axes[0]
    assert _collection(ax, "minor_ticks_x") is None
    assert ax.xaxis.get_minorticklocs().size > 0


# --- the PNG ----------------------------------------------------------------------------------------
def test_png_has_the_pixels_of_matplotlibs_own_writer():
    fig = _sensitivity_figure().figure
    with matplotlib.rc_context(plots._rc()):
        ours = figure_png(fig, 100)
        theirs = io.BytesIO()
        fig.savefig(theirs, format="png", dpi=100)
    a, b = mpimg.imread(io.BytesIO(ours)), mpimg.imread(io.BytesIO(theirs.getvalue()))
    assert a.shape == (440, 640, 3) and b.shape == (440, 640, 4)  # opaque: RGB, without the alpha
    assert np.all(b[..., 3] == 1.0) and np.array_equal(a, b[..., :3])
    fig.patch.set_alpha(0.0)  # a transparent figure keeps its alpha channel
    with matplotlib.rc_context({**plots._rc(), "savefig.facecolor": "none"}):
        assert mpimg.imread(io.BytesIO(figure_png(fig, 50))).shape == (220, 320, 4)


# --- drawing in parallel ------------------------------------------------------------------------------
needs_fork = pytest.mark.skipif(not figure_pool.fork_is_safe(), reason="forking is not safe in this process")


@needs_fork
def test_parallel_drawing_writes_the_same_pngs_and_index_as_serial(small_study, tmp_path):
    run = read_run(small_study)
    specs = figure_specs(run, axis_loops(run))
    serial = draw_figures(run, specs, tmp_path / "serial", workers=1)
    parallel = draw_figures(run, specs, tmp_path / "parallel", workers=2)
    assert [f.path.name for f in serial] == [f.path.name for f in parallel] == [f"{s.name}.png" for s in specs]
    for a, b in zip(serial, parallel):
        assert a.path.read_bytes() == b.path.read_bytes(), a.path.name
        assert (a.width_in, a.height_in, a.min_text_pt) == (b.width_in, b.height_in, b.min_text_pt)
    index = [json.loads((tmp_path / d / "index.json").read_text()) for d in ("serial", "parallel")]
    assert index[0] == index[1] and len(index[0]) == len(specs)


def _failing():
    raise DataError("F has 0 finite points; expected the filter's response on the grid")


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=needs_fork)])
def test_a_failed_figure_is_named_and_the_others_are_kept(small_study, tmp_path, workers):
    run = read_run(small_study)
    specs = figure_specs(run, axis_loops(run))
    good = [s for s in specs if s.name.startswith(("sensitivity", "error_time"))]
    bad = FigureSpec("broken_x", "a figure that cannot be drawn", ("design",), _failing)
    with pytest.raises(DataError, match=r"1 figure could not be drawn: figure broken_x: F has 0 finite points"):
        draw_figures(run, [good[0], bad, good[1]], tmp_path, workers=workers)
    index = json.loads((tmp_path / "index.json").read_text())
    assert sorted(index) == sorted(s.name for s in good)  # what was drawn is recorded
    assert all((tmp_path / f"{s.name}.png").is_file() for s in good) and not (tmp_path / "broken_x.png").exists()


@needs_fork
def test_a_child_that_dies_is_an_error_naming_the_figure(small_study, tmp_path):
    run = read_run(small_study)
    specs = figure_specs(run, axis_loops(run))
    dying = FigureSpec("dies_x", "a figure whose process ends", ("design",), lambda: os._exit(3))
    with pytest.raises(RuntimeError, match=r"figure dies_x: not drawn: a drawing process ended unexpectedly"):
        draw_figures(run, [dying, specs[1]], tmp_path, workers=2)
    shutil.rmtree(tmp_path)


def test_a_tick_label_on_the_end_of_an_axis_gets_room_from_the_panel_above():
    # Two stacked panels whose y limits are tick values: the top label of the lower panel and the
    # bottom label of the upper one are centred on the panels' edges, half a label beyond them.
    from matplotlib.figure import Figure

    from casapeak.report.figure_layout import finish

    with matplotlib.rc_context(plots._rc()):
        fig = Figure(figsize=(4.0, 3.0), dpi=100)
        top, low = fig.subplots(2, 1, sharex=True)
        for ax in (top, low):
            ax.plot([0.0, 1.0], [0.0, 100.0])
            ax.set_ylim(0.0, 100.0)
            ax.tick_params(labelsize=14)  # labels large against the gaps' padding
        finish(fig, [[top], [low]])
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    labels = [t for t in low.texts if t.get_gid() == "tick_label_y"]
    assert [t.get_text() for t in labels][-1] == "100"
    assert not any(_overlap(t.get_window_extent(renderer), top.get_window_extent(renderer)) for t in labels)
    labels = [t for t in top.texts if t.get_gid() == "tick_label_y"]
    assert labels[0].get_text() == "0"
    assert not any(_overlap(t.get_window_extent(renderer), low.get_window_extent(renderer)) for t in labels)
    low_top = next(t for t in low.texts if t.get_text() == "100").get_window_extent(renderer)
    top_bottom = next(t for t in top.texts if t.get_text() == "0").get_window_extent(renderer)
    assert low_top.y1 < top_bottom.y0  # the two labels meeting in the gap do not touch


def test_png_writer_round_trips_through_an_independent_decoder():
    from PIL import Image

    from casapeak.report.png import png_bytes

    rng = np.random.default_rng(7)
    for channels, mode in ((3, "RGB"), (4, "RGBA")):
        pixels = rng.integers(0, 256, size=(5, 7, channels), dtype=np.uint8)
        image = Image.open(io.BytesIO(png_bytes(pixels, software="casapeak test")))
        assert image.mode == mode and image.size == (7, 5) and image.info["Software"] == "casapeak test"
        assert np.array_equal(np.asarray(image), pixels)
    with pytest.raises(DataError, match="uint8 of shape"):
        png_bytes(np.zeros((5, 7, 2), dtype=np.uint8))


def test_worker_count_from_the_environment_and_the_load(monkeypatch):
    from casapeak.exceptions import ConfigError

    monkeypatch.setattr(figure_pool.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(figure_pool.os, "getloadavg", lambda: (1.2, 1.0, 1.0))  # this process and a little
    assert figure_pool.default_workers() == 2
    monkeypatch.setattr(figure_pool.os, "getloadavg", lambda: (3.0, 3.0, 3.0))  # both cores busy elsewhere
    assert figure_pool.default_workers() == 1
    monkeypatch.setattr(figure_pool.os, "getloadavg", lambda: (2.1, 2.0, 2.0))  # less than a core idle
    assert figure_pool.default_workers() == 1
    monkeypatch.setenv(figure_pool.WORKERS_ENV, "3")
    assert figure_pool.default_workers() == 3
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(figure_pool.WORKERS_ENV, bad)
        with pytest.raises(ConfigError, match=f"CASAPEAK_REPORT_WORKERS must be a whole number of at least 1.*{bad}"):
            figure_pool.default_workers()
